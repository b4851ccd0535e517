"""REDQ: Randomized Ensembled Double Q-learning (Chen et al., 2021).

REDQ lets an off-policy learner take many gradient steps per collected
transition (the update-to-data ratio G, here 20) without its critics
running away, which makes it very sample efficient: on the real RealAnt it
learns to stand, turn and walk in under 10 minutes of practice. As in the
RealAnt experiments it is built on TD3 (td3.py: deterministic actor and its
pre-activation penalty, exploration noise, target policy smoothing), with
three changes:

1. an ensemble of N critics (N=10), all trained towards the same target;
2. in-target minimisation over a random subset M of them (M=2, drawn anew
   for every update), which controls the overestimation bias better than
   the min over all N would (that would underestimate):
       y = r + gamma (1 - terminated) min_{i in M} Q'_i(s', a'),
       a' = clip(mu'(s') + eps, -1, 1), eps clipped Gaussian smoothing noise;
3. the actor climbs the ensemble MEAN, (1/N) sum_i Q_i(s, a), which is
   less noisy than any one critic.

The N critics are one batched `CriticEnsemble` (networks.py), so the G x N
critic updates per transition are G batched updates, not G x N small ones.
The target critics trail the online ones after every critic update; the
actor and its target move once every `policy_delay` critic updates
(default: once per G, i.e. once per collected transition).
(The REDQ paper builds the same three changes on SAC; with RealAnt's small,
never-positive stand and turn rewards, SAC's entropy bonus swamps the reward
until its temperature has shrunk, which TD3's fixed exploration noise avoids.)
"""
from dataclasses import dataclass

import torch

from rl_agents.replay_buffer import ReplayBatch
from rl_agents.targets import bellman_target, polyak_update
from rl_agents.td3 import TD3, TD3Config


@dataclass
class REDQConfig(TD3Config):
    """TD3's settings (hidden 256x256, lr 3e-4, gamma 0.99, tau 0.005, batch 256, noises) plus:"""

    num_critics: int = 10              # N: critics in the ensemble
    num_target_critics: int = 2        # M: random critics whose minimum forms each target
    utd_ratio: int = 20                # G: critic updates per collected transition
    policy_delay: int = 20             # critic updates per actor update


class REDQ(TD3):
    name = 'redq'

    def __init__(self, obs_dim: int, action_dim: int, config: REDQConfig | None = None, device=None):
        super().__init__(obs_dim, action_dim, config, device)
        c = self.config
        if not 1 <= c.num_target_critics <= c.num_critics:
            raise ValueError(f'num_target_critics (M={c.num_target_critics}) must be between 1 and '
                             f'num_critics (N={c.num_critics})')

    @staticmethod
    def _default_config():
        return REDQConfig()

    @torch.no_grad()
    def compute_critic_target(self, batch: ReplayBatch) -> torch.Tensor:
        """y = r + gamma (1 - terminated) min_{i in M} Q'_i(s', a'), a' the smoothed target action."""
        c = self.config
        # M of the N target critics, drawn without replacement; only those are evaluated.
        subset = torch.randperm(c.num_critics)[:c.num_target_critics].to(self.device)
        next_action = self.smoothed_target_action(batch.next_obs)
        next_q = self.critic_target(batch.next_obs, next_action, members=subset).min(dim=0).values  # [M, B] -> [B]
        return bellman_target(batch.rewards, batch.terminated, next_q, c.gamma, batch.steps)

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The Q the actor climbs: the ensemble mean (1/N) sum_i Q_i(s, a)."""
        return self.critic(obs, action).mean(dim=0)

    def _update_step(self, batch: ReplayBatch) -> dict:
        # All N critics regress on the same y (the loss summed over the ensemble).
        metrics = self._update_critics(batch)
        if (self.num_updates + 1) % self.config.policy_delay == 0:
            metrics.update(self._update_actor(batch))
            polyak_update(self.actor, self.actor_target, self.config.tau)
        # Target critics trail the online ones after every critic update: phi' <- (1 - tau) phi' + tau phi.
        polyak_update(self.critic, self.critic_target, self.config.tau)
        return metrics
