"""Checkpoints: everything a learner needs to resume after a restart, written atomically.

A real robot's practice time is precious: a learner that crashes or is
stopped must pick up exactly where it was, with the same networks,
optimizer moments, entropy temperature, replay buffer, counters and random
number generators. Layout of a run directory:

    run_dir/checkpoints/
        ckpt_000007/           one complete checkpoint
            agent.pt           agent.state_dict(), counters, RNG states (torch.save)
            replay_buffer.npz  ReplayBuffer.save
            counters.json      the counters again, for people and scripts
        ckpt_000008/           the newest; older ones beyond `keep` are deleted

A checkpoint is first written into a hidden temporary directory and then
renamed into place; a rename is atomic, so a directory named ckpt_* is
always complete and `load_latest` simply takes the highest number. A crash
while saving leaves only a hidden temporary directory, removed by the next
save.

Typical use in a learner:

    checkpoint = load_latest(run_dir)
    counters = checkpoint.restore(agent, buffer) if checkpoint else {'episode': 0, 'env_steps': 0}
    ...
    save_checkpoint(run_dir, agent, buffer, counters)
"""
import json
import os
import random
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

CHECKPOINT_DIR = 'checkpoints'
_NAME = re.compile(r'^ckpt_(\d{6,})$')


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def capture_rng_state() -> dict:
    """The states of the global generators, in types that torch.load(weights_only=True) accepts."""
    np_state = np.random.get_state(legacy=False)
    return {
        'python': random.getstate(),
        'numpy': {'bit_generator': np_state['bit_generator'],
                  'key': np_state['state']['key'].tolist(), 'pos': int(np_state['state']['pos']),
                  'has_gauss': int(np_state['has_gauss']), 'gauss': float(np_state['gauss'])},
        'torch': torch.get_rng_state(),
        'torch_cuda': torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def restore_rng_state(state: dict) -> None:
    """Put the global generators back in the states `capture_rng_state` returned."""
    random.setstate(_as_tuples(state['python']))
    np_state = state['numpy']
    np.random.set_state({'bit_generator': np_state['bit_generator'],
                         'state': {'key': np.array(np_state['key'], dtype=np.uint32), 'pos': np_state['pos']},
                         'has_gauss': np_state['has_gauss'], 'gauss': np_state['gauss']})
    torch.set_rng_state(state['torch'])
    # CUDA states come back only onto the same number of GPUs; a run moved to another machine
    # keeps going with fresh GPU generators, which changes noise draws but not correctness.
    if torch.cuda.is_available() and len(state['torch_cuda']) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state['torch_cuda'])


def _as_tuples(value):
    # random.setstate needs tuples; a round trip through some serialisers yields lists.
    return tuple(_as_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


def _checkpoint_dirs(run_dir: Path) -> list:
    root = run_dir / CHECKPOINT_DIR
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if p.is_dir() and (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(run_dir, agent, buffer, counters: dict, keep: int = 2) -> Path:
    """Write agent, replay buffer, counters and RNG states as the newest checkpoint; return its path.

    counters: the learner's progress, e.g. {'episode': 12, 'env_steps': 4800}; the agent's
    own update count travels in its state. Only the newest `keep` checkpoints are kept.
    """
    if keep < 1:
        raise ValueError(f'keep must be at least 1, got {keep}')
    run_dir = Path(run_dir)
    root = run_dir / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob('.tmp_*'):        # left behind by a save that crashed
        shutil.rmtree(stale, ignore_errors=True)
    existing = _checkpoint_dirs(run_dir)
    number = int(_NAME.match(existing[-1].name).group(1)) + 1 if existing else 1
    final = root / f'ckpt_{number:06d}'
    counters = {key: int(value) for key, value in counters.items()}

    tmp = Path(tempfile.mkdtemp(prefix='.tmp_', dir=root))
    try:
        with open(tmp / 'agent.pt', 'wb') as f:
            torch.save({'agent': agent.state_dict(), 'counters': counters, 'rng': capture_rng_state()}, f)
            f.flush()
            os.fsync(f.fileno())
        buffer.save(tmp / 'replay_buffer.npz')
        with open(tmp / 'counters.json', 'w') as f:
            json.dump({**counters, 'agent_updates': agent.num_updates, 'algorithm': agent.name}, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        os.rename(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for old in _checkpoint_dirs(run_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


@dataclass
class Checkpoint:
    """A checkpoint read from disk, ready to be restored into an agent and a buffer."""

    path: Path
    counters: dict
    agent_state: dict
    rng_state: dict

    @property
    def algorithm(self) -> str:
        return self.agent_state['algorithm']

    def restore(self, agent, buffer) -> dict:
        """Load the agent and the buffer, restore the global RNG states; return the counters."""
        agent.load_state_dict(self.agent_state)
        buffer.load(self.path / 'replay_buffer.npz')
        restore_rng_state(self.rng_state)
        return dict(self.counters)


def load_latest(run_dir) -> Checkpoint | None:
    """The newest complete checkpoint under run_dir, or None when there is none yet.

    Tensors are read onto the CPU; `restore` copies them onto the agent's device.
    """
    dirs = _checkpoint_dirs(Path(run_dir))
    if not dirs:
        return None
    path = dirs[-1]
    data = torch.load(path / 'agent.pt', map_location='cpu', weights_only=True)
    return Checkpoint(path=path, counters=data['counters'], agent_state=data['agent'], rng_state=data['rng'])
