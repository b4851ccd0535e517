"""Observation normalisation: every observation value brought to a comparable scale.

A robot's observation mixes quantities of very different sizes. RealAnt's
torso height varies by millimetres (standard deviation about 0.01 m) while
its joint velocities swing by several rad/s; fed raw to a network, the
feature the stand reward depends on is a thousand times smaller than its
neighbours, and in the stand runs the critics learnt it late or not at all.
Here each value is standardised,

    x_norm = clip((x - mean) / (std + eps), -clip, clip),

with mean and std measured once, on the observations in the replay buffer
when the agent first trains (the random warm-up episodes), and then frozen.
Frozen rather than running statistics: the networks learn a function of
x_norm, and statistics that kept moving would change that function under
them at every episode; the warm-up's random actions also visit a wider
range of states than the policy later does. The clip bounds what a value
far outside the warm-up's range (a joint velocity spike, a flip) feeds the
networks. The statistics are part of the agent's saved state.
"""
import numpy as np
import torch
from torch import nn


class ObservationNormalizer(nn.Module):
    """Standardises observations with statistics fitted once; the identity until `fit` is called."""

    def __init__(self, obs_dim: int, clip: float = 10.0, eps: float = 1e-3):
        super().__init__()
        self.clip, self.eps = float(clip), float(eps)
        self.register_buffer('mean', torch.zeros(obs_dim))
        self.register_buffer('std', torch.ones(obs_dim))
        self.register_buffer('fitted', torch.tensor(False))

    def fit(self, observations: np.ndarray) -> None:
        """Measure mean and std per value over `observations` [n, obs_dim] and freeze them."""
        observations = np.asarray(observations, dtype=np.float64)
        if observations.ndim != 2 or observations.shape[1] != self.mean.shape[0] or observations.shape[0] < 2:
            raise ValueError(f'fitting the observation normaliser needs at least 2 observations of '
                             f'{self.mean.shape[0]} values, got an array of shape {observations.shape}')
        self.mean.copy_(torch.as_tensor(observations.mean(axis=0)))
        self.std.copy_(torch.as_tensor(observations.std(axis=0)))
        self.fitted.fill_(True)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not bool(self.fitted):
            return obs
        return ((obs - self.mean) / (self.std + self.eps)).clamp(-self.clip, self.clip)
