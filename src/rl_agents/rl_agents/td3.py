"""TD3: Twin Delayed Deep Deterministic policy gradient (Fujimoto et al., 2018).

A deterministic actor mu(s) and two critics Q_1, Q_2 trained from the same
replay buffer. TD3 adds three fixes to DDPG against the overestimation that
a policy maximising a learned Q exploits:

1. clipped double Q: the target takes the minimum of the two target critics;
2. target policy smoothing: the target action gets clipped Gaussian noise,
   so the critic cannot peak on one narrow action;
3. delayed policy updates: the actor and the target networks move once per
   `policy_delay` critic updates, after the critics have caught up.

Exploration adds Gaussian noise N(0, exploration_noise) to mu(s).

One addition: the actor loss penalises the size of the action before tanh,
    L_actor = -mean_B Q(s, mu(s)) + lambda mean_{B,j} u_j(s)^2,   mu(s) = tanh(u(s)).
Without it, on RealAnt the actor ran into the corners of the action cube
within the first training round and stayed there: where tanh saturates its
gradient vanishes, so even a critic that later prefers the inside of the
range cannot pull the actor back (docs/BENCHMARKS.md, "actor saturation").
The penalty acts before tanh, where its gradient does not vanish; lambda =
0.01 leaves actions inside about ±0.95 free to follow the critic. (On stand
it stopped the saturation for REDQ in the graph and for TD3 on ground-truth
observations, not for TD3 on the graph's noisier ones.)
REDQ (redq.py) is built on this class, as in the RealAnt experiments.
"""
import copy
from dataclasses import dataclass

import torch

from rl_agents.base import OffPolicyAgent, adam
from rl_agents.networks import CriticEnsemble, DeterministicActor
from rl_agents.replay_buffer import ReplayBatch
from rl_agents.targets import bellman_target, polyak_update


@dataclass
class TD3Config:
    hidden_sizes: tuple = (256, 256)   # hidden layers of the actor and of each critic
    actor_lr: float = 3e-4             # Adam learning rate of the actor
    critic_lr: float = 3e-4            # Adam learning rate of the critics
    gamma: float = 0.99                # discount factor
    n_step: int = 1                    # rewards summed per target (n_step.py); >1 helps when rewards come late
    tau: float = 0.005                 # Polyak averaging rate of the target networks
    batch_size: int = 256              # transitions per gradient step
    utd_ratio: int = 1                 # gradient steps per collected transition
    num_critics: int = 2               # critics in the ensemble (2: TD3's twin critics)
    normalize_observations: bool = True  # standardise observations (normalization.py)
    policy_delay: int = 2              # critic updates per actor / target update
    policy_noise: float = 0.2          # std of the target policy smoothing noise
    noise_clip: float = 0.5            # the smoothing noise is clipped to [-noise_clip, noise_clip]
    exploration_noise: float = 0.1     # std of the Gaussian noise added to actions when exploring
    preactivation_penalty: float = 0.01  # lambda: weight of mean u_j^2, u the actor's pre-tanh output


class TD3(OffPolicyAgent):
    name = 'td3'
    _saved_attributes = ('actor', 'actor_target', 'critic', 'critic_target', 'actor_optimizer', 'critic_optimizer')

    def __init__(self, obs_dim: int, action_dim: int, config: TD3Config | None = None, device=None):
        super().__init__(obs_dim, action_dim, config or self._default_config(), device)
        c = self.config
        self.actor = DeterministicActor(obs_dim, action_dim, c.hidden_sizes).to(self.device)
        self.critic = CriticEnsemble(c.num_critics, obs_dim, action_dim, c.hidden_sizes).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)

    @staticmethod
    def _default_config():
        return TD3Config()

    def _policy_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action = self.actor(obs)
        if not deterministic:
            action = action + self.config.exploration_noise * torch.randn_like(action)
        return action

    def smoothed_target_action(self, next_obs: torch.Tensor) -> torch.Tensor:
        """a' = clip(mu'(s') + eps, -1, 1), eps = clip(N(0, policy_noise), -noise_clip, noise_clip)."""
        c = self.config
        next_action = self.actor_target(next_obs)
        smoothing = (c.policy_noise * torch.randn_like(next_action)).clamp(-c.noise_clip, c.noise_clip)
        return (next_action + smoothing).clamp(-1.0, 1.0)

    @torch.no_grad()
    def compute_critic_target(self, batch: ReplayBatch) -> torch.Tensor:
        """y = r + gamma (1 - terminated) min_{i=1,2} Q'_i(s', a'), a' the smoothed target action."""
        next_action = self.smoothed_target_action(batch.next_obs)
        next_q = self.critic_target(batch.next_obs, next_action).min(dim=0).values   # [2, B] -> [B]
        return bellman_target(batch.rewards, batch.terminated, next_q, self.config.gamma, batch.steps)

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The Q the actor climbs: Q_1(s, a), the deterministic policy gradient through critic 1."""
        return self.critic(obs, action)[0]

    def _update_actor(self, batch: ReplayBatch) -> dict:
        # Actor loss: -mean_B Q(s, mu(s)) + lambda mean_{B,j} u_j(s)^2, mu = tanh(u). The critics are
        # frozen: the gradient passes through them to the action but must only move the actor.
        self._set_requires_grad(self.critic, False)
        preactivation = self.actor.preactivation(batch.obs)
        policy_q = self.policy_q(batch.obs, torch.tanh(preactivation)).mean()
        preactivation_size = preactivation.pow(2).mean()
        actor_loss = -policy_q + self.config.preactivation_penalty * preactivation_size
        self._set_requires_grad(self.critic, True)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        return {'actor_loss': actor_loss, 'actor_preactivation_size': preactivation_size.detach()}

    def _update_step(self, batch: ReplayBatch) -> dict:
        metrics = self._update_critics(batch)
        if (self.num_updates + 1) % self.config.policy_delay == 0:
            metrics.update(self._update_actor(batch))
            # Targets trail the online networks: theta' <- (1 - tau) theta' + tau theta.
            polyak_update(self.actor, self.actor_target, self.config.tau)
            polyak_update(self.critic, self.critic_target, self.config.tau)
        return metrics
