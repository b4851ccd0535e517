"""QoS for recording and replaying a topic, decided the way rosbag2 decides it.

- The episode logger subscribes with `adapted_qos` of the publishers it discovers: reliable only if
  every publisher is reliable (so best-effort sensor streams still match), transient local only if
  every publisher is (so latched topics are received).
- mcap_play publishes with `replay_qos` of the `offered_qos_profiles` a recording kept: what the
  recorded publishers offered when they agree, so latched topics stay latched for late subscribers;
  ROS's default when they differ.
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


def profiles_agree(profiles) -> bool:
    return len({(p.reliability, p.durability) for p in profiles}) <= 1


def replay_qos(profiles) -> QoSProfile:
    """The QoS to replay a recorded topic with (rosbag2's player: the recorded offer when all recorded
    publishers agreed, else the default: reliable, volatile). Transient local keeps the recorded depth,
    so a late subscriber gets as many past messages as the original publishers kept; otherwise at
    least 10."""
    if not profiles or not profiles_agree(profiles):
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    offer = profiles[0]
    transient = offer.durability == DurabilityPolicy.TRANSIENT_LOCAL
    depth = max(p.depth for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth if transient else max(depth, DEFAULT_DEPTH),
                      reliability=offer.reliability, durability=offer.durability)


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
