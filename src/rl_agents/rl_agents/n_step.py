"""n-step returns: one transition per step, each carrying the next n rewards.

With a one-step target, y = r + gamma V(s'), an action is credited with what
follows it only through V(s'), one bootstrap per step. When the rewards come
late (RealAnt's camera sees the pose 100 ms = 2 control steps after it
happened, and the reward is computed from what the camera sees), the reward
of the step an action affects arrives two or three transitions later, and a
one-step target has to carry it back through as many bootstraps. An n-step
target carries it directly:

    y_k = sum_{i=0}^{m-1} gamma^i r_{k+i}  +  gamma^m (1 - terminated) V(s_{k+m}),

m = n, or fewer where the episode ended first. (The sum is of rewards the
behaviour policy earned, so for n > 1 the target is slightly biased towards
it: the usual price, small for n of a few steps.)

`NStepReturns` sits between the learner and the replay buffer: it takes
one-step transitions as they happen and hands back the n-step transitions
that are complete; the buffer stores m alongside so the target can use
gamma^m. With n = 1 it passes transitions through unchanged.
"""
import collections
from typing import NamedTuple

import numpy as np


class NStepTransition(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    reward: float           # sum_{i<steps} gamma^i r_{k+i}
    next_obs: np.ndarray    # s_{k+steps}, what the target bootstraps from
    terminated: bool
    steps: int              # m: how many rewards the sum holds


class NStepReturns:
    def __init__(self, n: int, gamma: float):
        if n < 1:
            raise ValueError(f'n_step must be at least 1, got {n}')
        self.n, self.gamma = int(n), float(gamma)
        self.window = collections.deque()   # (obs, action, reward) of the steps not yet handed out

    def _emit_oldest(self, next_obs, terminated: bool) -> NStepTransition:
        obs, action, _ = self.window[0]
        reward = sum(self.gamma ** i * r for i, (_, _, r) in enumerate(self.window))
        transition = NStepTransition(obs, action, float(reward), next_obs, terminated, len(self.window))
        self.window.popleft()
        return transition

    def add(self, obs, action, reward: float, next_obs, terminated: bool) -> list:
        """One step happened; return the n-step transitions it completes (a termination completes all)."""
        self.window.append((obs, action, float(reward)))
        if terminated:
            return [self._emit_oldest(next_obs, True) for _ in range(len(self.window))]
        if len(self.window) == self.n:
            return [self._emit_oldest(next_obs, False)]
        return []

    def truncate(self, last_next_obs) -> list:
        """The episode was cut short (time limit, arena): the open windows bootstrap from its last state."""
        return [self._emit_oldest(last_next_obs, False) for _ in range(len(self.window))]

    def clear(self) -> None:
        """Forget the open windows (an episode whose end could not be stored)."""
        self.window.clear()
