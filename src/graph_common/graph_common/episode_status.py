"""The `episode_status` message: one control step of an episode, stamped and self-describing.

Type diagnostic_msgs/DiagnosticArray (common_interfaces only; no custom
messages in the embedded default). header.stamp = the step's observation
stamp; one DiagnosticStatus named 'episode' whose `message` is the phase
('running', 'terminated', 'truncated') and whose KeyValues are

    episode (int), step (int), reward (float), return (float),
    terminated ('true'/'false'), truncated ('true'/'false'),
    reason (why it ended: flipped, left_arena, tracking_lost, time_limit),
    task, algorithm, seed (labels for the logs).

Gymnasium semantics: `terminated` = the task ended (no bootstrapping from
the next state); `truncated` = a time limit cut it (bootstrapping goes on).
Written by a robot's reward monitor; read by the learner and the episode
logger.
"""
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from graph_common.diagnostics import key_values

STATUS_NAME = 'episode'


@dataclass
class EpisodeStep:
    episode: int
    step: int
    reward: float
    episode_return: float
    terminated: bool = False
    truncated: bool = False
    reason: str = ''
    labels: dict = field(default_factory=dict)   # task, algorithm, seed

    @property
    def phase(self) -> str:
        return 'terminated' if self.terminated else 'truncated' if self.truncated else 'running'

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    def to_message(self, stamp, hardware_id: str = '') -> DiagnosticArray:
        values = {'episode': self.episode, 'step': self.step, 'reward': repr(float(self.reward)),
                  'return': repr(float(self.episode_return)), 'terminated': str(self.terminated).lower(),
                  'truncated': str(self.truncated).lower(), 'reason': self.reason, **self.labels}
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=STATUS_NAME, message=self.phase,
                                  hardware_id=hardware_id,
                                  values=key_values(values))
        message = DiagnosticArray(status=[status])
        message.header.stamp = stamp
        return message


def parse(message: DiagnosticArray) -> EpisodeStep:
    """The EpisodeStep in a message; ValueError naming the field when it is malformed."""
    for status in message.status:
        if status.name == STATUS_NAME or status.name.endswith(': ' + STATUS_NAME):
            values = {kv.key: kv.value for kv in status.values}
            return EpisodeStep(episode=_field(values, 'episode', int), step=_field(values, 'step', int),
                               reward=_field(values, 'reward', float),
                               episode_return=_field(values, 'return', float),
                               terminated=_field(values, 'terminated', _flag),
                               truncated=_field(values, 'truncated', _flag), reason=values.get('reason', ''),
                               labels={k: values[k] for k in ('task', 'algorithm', 'seed') if k in values})
    raise ValueError(f"episode_status has no DiagnosticStatus named '{STATUS_NAME}'")


def _flag(text: str) -> bool:
    return {'true': True, 'false': False}[text.strip().lower()]


def _field(values: dict, key: str, convert):
    if key not in values:
        raise ValueError(f"episode status lacks the KeyValue '{key}'")
    try:
        return convert(values[key])
    except (KeyError, ValueError):
        expected = "'true' or 'false'" if convert is _flag else f'a {convert.__name__}'
        raise ValueError(f"episode status KeyValue '{key}' is '{values[key]}', expected {expected}") from None
