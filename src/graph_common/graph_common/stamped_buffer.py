"""Recent messages of one topic, looked up by header stamp.

Transitions are aligned by stamps, not by arrival order: the pose, twist and
joint states of one control step arrive on different topics, in any order,
possibly one latency late. A node keeps a StampedBuffer per topic and asks
for the message at (or just before) a stamp.
"""
import bisect
import collections


def stamp_to_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class StampedBuffer:
    def __init__(self, capacity: int = 100):
        self._stamps = collections.deque(maxlen=capacity)
        self._messages = collections.deque(maxlen=capacity)

    def add(self, msg) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if self._stamps and stamp <= self._stamps[-1]:
            return  # out of order or repeated: the newest message wins, history is not rewritten
        self._stamps.append(stamp)
        self._messages.append(msg)

    def exact(self, stamp_ns: int):
        """The message stamped exactly `stamp_ns`, or None."""
        index = bisect.bisect_left(self._stamps, stamp_ns)
        if index < len(self._stamps) and self._stamps[index] == stamp_ns:
            return self._messages[index]
        return None

    def at_or_before(self, stamp_ns: int, tolerance_ns: int):
        """The newest message stamped in [stamp_ns - tolerance_ns, stamp_ns], or None."""
        index = bisect.bisect_right(self._stamps, stamp_ns) - 1
        if index >= 0 and stamp_ns - self._stamps[index] <= tolerance_ns:
            return self._messages[index]
        return None

    def latest(self):
        return self._messages[-1] if self._messages else None

    def clear(self) -> None:
        self._stamps.clear()
        self._messages.clear()
