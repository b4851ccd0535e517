"""QoS for a recorder or player that must match every publisher of a topic, the way rosbag2 decides it.

The episode logger subscribes with it (from the publishers it discovers) and mcap_play publishes with it
(from the `offered_qos_profiles` a recording kept): reliable only if every publisher was reliable, so
best-effort sensor streams still match, and transient local only if every publisher was, so latched
topics keep their last value for late subscribers.
"""
import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# rosbag2 before Jazzy wrote the policies as rmw's enum values, from Jazzy on as their names.
_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT,
                1: ReliabilityPolicy.RELIABLE, 2: ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'transient_local': DurabilityPolicy.TRANSIENT_LOCAL, 'volatile': DurabilityPolicy.VOLATILE,
               1: DurabilityPolicy.TRANSIENT_LOCAL, 2: DurabilityPolicy.VOLATILE}
DEFAULT_DEPTH = 10


def adapted_qos(profiles, depth: int = DEFAULT_DEPTH) -> QoSProfile:
    """The most demanding QoS that every one of `profiles` (QoSProfile) can still match; keep-last, at
    least `depth` deep. With no profiles: reliable, volatile (ROS's default)."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    transient = bool(profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    depth = max([depth] + [p.depth for p in profiles])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


def qos_profiles_from_yaml(text: str) -> list:
    """The QoSProfiles in a channel's `offered_qos_profiles` metadata (reliability, durability, depth;
    the rest is not needed to match). ValueError naming the entry that cannot be read."""
    if not text or not text.strip():
        return []
    entries = yaml.safe_load(text)
    if not isinstance(entries, list):
        raise ValueError(f'offered_qos_profiles is not a list: {text[:80]!r}')
    profiles = []
    for entry in entries:
        try:
            profiles.append(QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(entry.get('depth', 0))),
                                       reliability=_RELIABILITY[entry['reliability']],
                                       durability=_DURABILITY[entry['durability']]))
        except (AttributeError, KeyError, TypeError, ValueError) as error:
            raise ValueError(f'offered QoS profile {entry!r} cannot be read ({error!r})') from error
    return profiles
