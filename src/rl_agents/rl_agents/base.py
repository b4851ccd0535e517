"""What TD3, SAC and REDQ have in common, so that each algorithm file holds only its math.

An agent here is robot-agnostic: it sees observation vectors, actions in
[-1, 1], rewards and `terminated` flags, never a servo or a wheel. The
common interface, used by the learner node and the tests:

- `act(obs, deterministic)`: numpy in, numpy out, actions in [-1, 1].
  obs may be one observation [obs_dim] or a batch [B, obs_dim].
- `update(buffer, num_updates)`: that many gradient steps on minibatches
  from the replay buffer; returns the metrics averaged over them as floats.
  `updates_per_env_step` (the update-to-data ratio) says how many the
  algorithm wants per collected transition: 1 for TD3 and SAC, 20 for REDQ.
- `state_dict()` / `load_state_dict()`: networks, target networks,
  optimizers, entropy temperature and the update counter, so training
  resumes exactly (checkpoint.py adds the replay buffer and RNG states).

Subclasses implement `_policy_action` (acting), `compute_critic_target`
(the Bellman target y) and `_update_step` (one gradient step on one batch),
and list in `_saved_attributes` the modules and optimizers that make up their
state. What all three share lives here: the critic regression towards y
(`_update_critics`) and the observation normaliser (normalization.py), fitted
on the buffer at the first update when the config's `normalize_observations`
is set; the networks only ever see normalised observations.
"""
import dataclasses

import numpy as np
import torch
import torch.nn.functional as F

from rl_agents.device import pick_device
from rl_agents.normalization import ObservationNormalizer
from rl_agents.replay_buffer import ReplayBatch, ReplayBuffer


def config_from_dict(config_cls, values: dict | None):
    """Build a hyperparameter dataclass from a dict (e.g. parsed YAML), rejecting unknown keys by name."""
    values = dict(values or {})
    known = [f.name for f in dataclasses.fields(config_cls)]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f'{config_cls.__name__} has no setting {", ".join(unknown)}; '
                         f'known settings: {", ".join(known)}')
    if 'hidden_sizes' in values:
        values['hidden_sizes'] = tuple(int(h) for h in values['hidden_sizes'])
    return config_cls(**values)


def adam(parameters, lr: float) -> torch.optim.Adam:
    """Adam with PyTorch's fused implementation: one kernel for all tensors, on CPU and CUDA alike."""
    return torch.optim.Adam(parameters, lr=lr, fused=True)


class OffPolicyAgent:
    """Base class: acting on numpy arrays, the update loop, metrics and saved state."""

    name = ''                           # the registry name ('td3', 'sac', 'redq')
    _saved_attributes: tuple = ()       # attributes with state_dict(): networks and optimizers

    def __init__(self, obs_dim: int, action_dim: int, config, device=None):
        self.obs_dim = int(obs_dim)
        self.action_dim = int(action_dim)
        self.config = config
        self.device = pick_device('auto' if device is None else str(device))   # 'auto', 'cpu', 'cuda', a torch.device
        self.num_updates = 0            # gradient steps taken since training began
        self.obs_normalizer = ObservationNormalizer(self.obs_dim).to(self.device)

    @property
    def updates_per_env_step(self) -> int:
        """The update-to-data ratio: gradient steps the algorithm wants per new transition."""
        return self.config.utd_ratio

    # --- acting -----------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action(s) in [-1, 1] for one observation [obs_dim] or a batch [B, obs_dim]."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1:] != (self.obs_dim,) or obs.ndim not in (1, 2):
            raise ValueError(f'observation of shape {obs.shape} given; this agent expects '
                             f'({self.obs_dim},) or (batch, {self.obs_dim})')
        if not np.all(np.isfinite(obs)):
            raise ValueError('observation contains NaN or infinity')
        obs_t = self.obs_normalizer(torch.as_tensor(obs, device=self.device))
        with torch.no_grad():
            action = self._policy_action(obs_t.reshape(-1, self.obs_dim), deterministic)
        action = action.clamp(-1.0, 1.0).cpu().numpy()
        return action[0] if obs.ndim == 1 else action

    def _policy_action(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        raise NotImplementedError

    # --- learning ---------------------------------------------------------------------------------
    def update(self, buffer: ReplayBuffer, num_updates: int) -> dict:
        """Take `num_updates` gradient steps; return each metric averaged over the steps that produced it."""
        if self.config.normalize_observations and not bool(self.obs_normalizer.fitted) and num_updates > 0:
            self.obs_normalizer.fit(buffer.obs[:len(buffer)])
        totals, counts = {}, {}
        for _ in range(num_updates):
            batch = buffer.sample(self.config.batch_size, self.device)
            batch = batch._replace(obs=self.obs_normalizer(batch.obs), next_obs=self.obs_normalizer(batch.next_obs))
            for key, value in self._update_step(batch).items():
                # Summed as tensors: one device synchronisation at the end, not one per step.
                totals[key] = totals.get(key, 0.0) + value.detach()
                counts[key] = counts.get(key, 0) + 1
            self.num_updates += 1
        return {key: float(totals[key] / counts[key]) for key in totals}

    def _update_step(self, batch: ReplayBatch) -> dict:
        """One gradient step; returns 0-d tensors of metrics. `self.num_updates` counts earlier steps."""
        raise NotImplementedError

    def compute_critic_target(self, batch: ReplayBatch) -> torch.Tensor:
        """The Bellman target y [B] every critic regresses on."""
        raise NotImplementedError

    def _update_critics(self, batch: ReplayBatch) -> dict:
        # Critic loss: sum_i mean_B (Q_i(s, a) - y)^2, every critic of the ensemble towards the same y.
        y = self.compute_critic_target(batch)
        q = self.critic(batch.obs, batch.actions)                                      # [N, B]
        critic_loss = F.mse_loss(q, y.expand_as(q), reduction='none').mean(dim=1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        return {'critic_loss': critic_loss, 'q_mean': q.mean()}

    # --- saving -----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {
            'algorithm': self.name, 'obs_dim': self.obs_dim, 'action_dim': self.action_dim,
            'config': dataclasses.asdict(self.config), 'num_updates': self.num_updates,
        }
        for attribute in self._all_saved_attributes():
            state[attribute] = getattr(self, attribute).state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        found = (state.get('algorithm'), state.get('obs_dim'), state.get('action_dim'))
        expected = (self.name, self.obs_dim, self.action_dim)
        if found != expected:
            raise ValueError(f'saved state is for (algorithm, obs_dim, action_dim) = {found}, '
                             f'this agent is {expected}')
        missing = [attribute for attribute in self._all_saved_attributes() if attribute not in state]
        if missing:
            raise ValueError(f'saved {self.name} state has no {", ".join(missing)}: it was written by '
                             f'another version of {self.name}; start a new run directory')
        for attribute in self._all_saved_attributes():
            getattr(self, attribute).load_state_dict(state[attribute])
        self.num_updates = int(state['num_updates'])

    def _all_saved_attributes(self) -> tuple:
        return ('obs_normalizer', *self._saved_attributes)

    @staticmethod
    def _set_requires_grad(module: torch.nn.Module, flag: bool) -> None:
        """Freeze or unfreeze a network (the critics while the actor learns through them)."""
        for p in module.parameters():
            p.requires_grad_(flag)
