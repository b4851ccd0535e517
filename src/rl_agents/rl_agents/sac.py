"""SAC: Soft Actor-Critic with automatic entropy tuning (Haarnoja et al., 2018).

Maximum-entropy RL: the agent maximises reward plus alpha times the entropy
of its stochastic policy, which keeps it exploring and makes it less eager
to exploit errors in its critics. The soft state value is

    V(s) = E_{a ~ pi(.|s)} [ Q(s, a) - alpha log pi(a|s) ].

- Critics: twin Q_1, Q_2 (clipped double Q, as in TD3) regress on
  y = r + gamma (1 - terminated) V(s'), V from one sample a' ~ pi(.|s') and
  the min of the target critics.
- Actor: a squashed Gaussian, trained through the reparameterisation trick
  to maximise E[min_i Q_i(s, a) - alpha log pi(a|s)].
- Temperature: alpha is learned so that the policy's entropy stays near
  `target_entropy` (default -|A|, the heuristic of the SAC paper).

The critics regress on y with the loss shared by all three algorithms
(base.OffPolicyAgent._update_critics).
"""
import copy
from dataclasses import dataclass

import torch

from rl_agents.base import OffPolicyAgent, adam
from rl_agents.networks import CriticEnsemble, EntropyTemperature, SquashedGaussianActor
from rl_agents.replay_buffer import ReplayBatch
from rl_agents.targets import bellman_target, polyak_update


@dataclass
class SACConfig:
    hidden_sizes: tuple = (256, 256)   # hidden layers of the actor and of each critic
    actor_lr: float = 3e-4             # Adam learning rate of the actor
    critic_lr: float = 3e-4            # Adam learning rate of the critics
    alpha_lr: float = 3e-4             # Adam learning rate of log(alpha)
    gamma: float = 0.99                # discount factor
    n_step: int = 1                    # rewards summed per target (n_step.py); >1 helps when rewards come late
    tau: float = 0.005                 # Polyak averaging rate of the target critics
    batch_size: int = 256              # transitions per gradient step
    utd_ratio: int = 1                 # gradient steps per collected transition
    num_critics: int = 2               # critics in the ensemble (2: SAC's twin critics)
    normalize_observations: bool = True  # standardise observations (normalization.py)
    initial_alpha: float = 1.0         # entropy temperature at the start
    autotune_alpha: bool = True        # learn alpha; False keeps initial_alpha fixed
    target_entropy: float | None = None  # entropy alpha aims for; None means -action_dim


class SAC(OffPolicyAgent):
    name = 'sac'
    _saved_attributes = ('actor', 'critic', 'critic_target', 'temperature',
                         'actor_optimizer', 'critic_optimizer', 'alpha_optimizer')

    def __init__(self, obs_dim: int, action_dim: int, config: SACConfig | None = None, device=None):
        super().__init__(obs_dim, action_dim, config or self._default_config(), device)
        c = self.config
        self.target_entropy = -float(action_dim) if c.target_entropy is None else float(c.target_entropy)
        self.actor = SquashedGaussianActor(obs_dim, action_dim, c.hidden_sizes).to(self.device)
        self.critic = CriticEnsemble(c.num_critics, obs_dim, action_dim, c.hidden_sizes).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.temperature = EntropyTemperature(c.initial_alpha).to(self.device)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)
        self.alpha_optimizer = adam(self.temperature.parameters(), lr=c.alpha_lr)

    @staticmethod
    def _default_config():
        return SACConfig()

    def _policy_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action, _ = self.actor(obs, deterministic=deterministic)
        return action

    @torch.no_grad()
    def compute_critic_target(self, batch: ReplayBatch) -> torch.Tensor:
        """y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s')), a' ~ pi(.|s')."""
        next_action, next_log_prob = self.actor(batch.next_obs)
        next_q = self.critic_target(batch.next_obs, next_action).min(dim=0).values    # [N, B] -> [B]
        next_value = next_q - self.temperature.alpha * next_log_prob
        return bellman_target(batch.rewards, batch.terminated, next_value, self.config.gamma, batch.steps)

    def policy_q(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The Q the actor climbs: min_i Q_i(s, a) over the twin critics."""
        return self.critic(obs, action).min(dim=0).values

    def _update_actor_and_temperature(self, batch: ReplayBatch) -> dict:
        # Actor loss: mean_B [alpha log pi(a|s) - Q(s, a)], a = tanh(mu + sigma eps) reparameterised.
        # The critics are frozen: the gradient reaches them but must only move the actor.
        alpha = self.temperature.alpha.detach()
        action, log_prob = self.actor(batch.obs)
        self._set_requires_grad(self.critic, False)
        actor_loss = (alpha * log_prob - self.policy_q(batch.obs, action)).mean()
        self._set_requires_grad(self.critic, True)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        metrics = {'actor_loss': actor_loss, 'entropy': -log_prob.detach().mean(), 'alpha': alpha}

        if self.config.autotune_alpha:
            # Temperature loss: -mean_B [log alpha (log pi(a|s) + target_entropy)]:
            # alpha grows while the entropy -log pi is below the target and shrinks above it.
            alpha_loss = -(self.temperature.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_optimizer.step()
            metrics['alpha_loss'] = alpha_loss
        return metrics

    def _update_step(self, batch: ReplayBatch) -> dict:
        metrics = self._update_critics(batch)
        metrics.update(self._update_actor_and_temperature(batch))
        # Target critics trail the online ones: phi' <- (1 - tau) phi' + tau phi.
        polyak_update(self.critic, self.critic_target, self.config.tau)
        return metrics
