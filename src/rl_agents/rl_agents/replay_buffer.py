"""A replay buffer: the learner's memory of every transition it has seen.

Off-policy algorithms (TD3, SAC, REDQ) learn from transitions
(obs, action, reward, next_obs, terminated) sampled uniformly from
everything collected so far. The buffer is a ring of preallocated numpy
arrays: when it is full, the oldest transition is overwritten.

Gymnasium semantics: only `terminated` (the task really ended: the robot
fell, the goal was reached) stops the Bellman target from bootstrapping.
An episode cut by a time limit or by the operator is *truncated*; its last
transition is stored with `terminated=False` and its real next observation,
because the state after it still had a future. That is why there is no
`truncated` column here: the buffer stores what the target needs. `steps`
is how many rewards `reward` sums (1, or up to n for n-step returns,
n_step.py), so the target discounts its bootstrap by gamma^steps.

`save`/`load` write everything, including the sampling RNG's state, so a
learner that restarts resumes exactly where it stopped. The file is written
to a temporary name and renamed into place, so a crash mid-write leaves the
previous file intact.
"""
import json
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch


class ReplayBatch(NamedTuple):
    """A batch of transitions as float32 tensors on one device, the first axis the batch."""

    obs: torch.Tensor          # [B, *obs_shape]
    actions: torch.Tensor      # [B, action_dim]
    rewards: torch.Tensor      # [B]
    next_obs: torch.Tensor     # [B, *obs_shape]
    terminated: torch.Tensor   # [B], 1.0 where the episode ended in a terminal state
    steps: torch.Tensor | None = None   # [B], rewards summed in `rewards` (None: all one-step)


class ReplayBuffer:
    """A fixed-capacity ring buffer of transitions, sampled uniformly with replacement."""

    _COLUMNS = ('obs', 'actions', 'rewards', 'next_obs', 'terminated', 'steps')

    def __init__(self, obs_shape, action_dim: int, capacity: int, seed: int | None = None):
        """Preallocate room for `capacity` transitions.

        obs_shape: int or tuple, the shape of one observation vector.
        seed: seeds the buffer's own sampling RNG (saved with the buffer).
        """
        if capacity <= 0:
            raise ValueError(f'replay buffer capacity must be positive, got {capacity}')
        self.obs_shape = (int(obs_shape),) if np.isscalar(obs_shape) else tuple(int(d) for d in obs_shape)
        self.action_dim = int(action_dim)
        self.capacity = int(capacity)
        self.rng = np.random.default_rng(seed)
        self.obs = np.zeros((self.capacity, *self.obs_shape), dtype=np.float32)
        self.actions = np.zeros((self.capacity, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, *self.obs_shape), dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)
        self.steps = np.ones(self.capacity, dtype=np.float32)
        self.position = 0   # where the next transition goes
        self.size = 0       # how many slots hold a transition

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward: float, next_obs, terminated: bool, steps: int = 1) -> None:
        """Store one transition. Pass `terminated` only: a truncation is not a terminal state.

        `steps`: how many rewards `reward` sums (n-step returns); 1 for an ordinary transition.
        """
        obs = np.asarray(obs, dtype=np.float32)
        next_obs = np.asarray(next_obs, dtype=np.float32)
        action = np.asarray(action, dtype=np.float32)
        if obs.shape != self.obs_shape or next_obs.shape != self.obs_shape:
            raise ValueError(f'observation shape {obs.shape} / next observation shape {next_obs.shape} '
                             f'does not match the buffer\'s {self.obs_shape}')
        if action.shape != (self.action_dim,):
            raise ValueError(f'action shape {action.shape} does not match the buffer\'s ({self.action_dim},)')
        if not (np.all(np.isfinite(obs)) and np.all(np.isfinite(next_obs))
                and np.all(np.isfinite(action)) and np.isfinite(reward)):
            raise ValueError('transition contains NaN or infinity; not stored')
        if int(steps) < 1:
            raise ValueError(f'a transition sums at least one reward, got steps={steps}')
        i = self.position
        self.obs[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = float(bool(terminated))
        self.steps[i] = int(steps)
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, device: torch.device | str = 'cpu') -> ReplayBatch:
        """Draw `batch_size` transitions uniformly (with replacement) as tensors on `device`."""
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        idx = self.rng.integers(0, self.size, size=batch_size)
        return ReplayBatch(*(torch.from_numpy(getattr(self, name)[idx]).to(device) for name in self._COLUMNS))

    def save(self, path) -> None:
        """Write the filled part of the buffer, its position and its RNG state to `path` (npz), atomically."""
        path = Path(path)
        arrays = {name: getattr(self, name)[:self.size] for name in self._COLUMNS}
        meta = {
            'obs_shape': list(self.obs_shape), 'action_dim': self.action_dim,
            'capacity': self.capacity, 'position': self.position, 'size': self.size,
            'rng_state': self.rng.bit_generator.state,
        }
        fd, tmp_name = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
        try:
            with os.fdopen(fd, 'wb') as f:
                np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp_name, path)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise

    def load(self, path) -> None:
        """Replace this buffer's contents with those saved at `path` (same shapes required)."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data['meta']))
            if tuple(meta['obs_shape']) != self.obs_shape or meta['action_dim'] != self.action_dim:
                raise ValueError(f"saved buffer holds observations {tuple(meta['obs_shape'])} and actions "
                                 f"({meta['action_dim']},); this buffer expects {self.obs_shape} and "
                                 f"({self.action_dim},)")
            if meta['capacity'] != self.capacity:
                raise ValueError(f"saved buffer has capacity {meta['capacity']}, this one {self.capacity}")
            for name in self._COLUMNS:
                column = getattr(self, name)
                if name == 'steps' and name not in data:
                    column[:] = 1     # saved before n-step returns existed: all one-step transitions
                    continue
                column[:meta['size']] = data[name]
                column[meta['size']:] = 1 if name == 'steps' else 0
        self.position = meta['position']
        self.size = meta['size']
        self.rng.bit_generator.state = meta['rng_state']
