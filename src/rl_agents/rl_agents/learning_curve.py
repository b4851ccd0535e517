"""The learning curve of a run: episode returns against practice time, as a PNG."""
import json
from pathlib import Path

import matplotlib
matplotlib.use('Agg')   # files only; no display on a robot or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

EPISODES_FILE = 'episodes.jsonl'


def append_episode(run_dir, record: dict) -> None:
    """Add one finished episode's record (one JSON line) to the run's log of episodes."""
    with open(Path(run_dir) / EPISODES_FILE, 'a') as f:
        f.write(json.dumps(record) + '\n')
        f.flush()


def read_episodes(run_dir) -> list:
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def keep_episodes(run_dir, count: int) -> int:
    """Keep the records of episodes 0 .. count-1 only; return how many later ones were dropped.

    A resumed run calls this with its checkpoint's episode count: a record written after the last
    checkpoint belongs to an episode that runs again.
    """
    episodes = read_episodes(run_dir)
    kept = [e for e in episodes if e['episode'] < count]
    if len(kept) < len(episodes):
        path = Path(run_dir) / EPISODES_FILE
        tmp = path.with_suffix('.tmp')
        tmp.write_text(''.join(json.dumps(e) + '\n' for e in kept))
        tmp.replace(path)
    return len(episodes) - len(kept)


def plot_learning_curve(run_dir, title: str, control_rate_hz: float) -> Path:
    """Write run_dir/learning_curve.png: return of each episode over minutes of practice."""
    episodes = read_episodes(run_dir)
    minutes = np.cumsum([e['steps'] for e in episodes]) / control_rate_hz / 60.0
    returns = np.array([e['return'] for e in episodes])
    warmup = np.array([e.get('warmup', False) for e in episodes], dtype=bool)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    if len(episodes):
        ax.plot(minutes[warmup], returns[warmup], 'o', color='0.6', label='random warm-up')
        ax.plot(minutes[~warmup], returns[~warmup], 'o-', color='tab:blue', label='learning')
        if (~warmup).sum() >= 5:
            window = 5
            smooth = np.convolve(returns[~warmup], np.ones(window) / window, mode='valid')
            ax.plot(minutes[~warmup][window - 1:], smooth, '-', color='tab:orange', lw=2, label='mean of 5')
    ax.set_xlabel('practice (minutes at the control rate)')
    ax.set_ylabel('episode return')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc='best')
    fig.tight_layout()
    path = Path(run_dir) / 'learning_curve.png'
    fig.savefig(path)
    plt.close(fig)
    return path
