"""How fast the learner updates: REDQ critic updates per second, batched ensemble vs a Python loop.

Run:  tools/with_env python bench/learner_throughput.py [--device auto] [--updates 30] [--rounds 9] [--threads N]

REDQ's cost is its critics: N=10 of them, each updated G=20 times per
collected transition. rl_agents evaluates the ten critics as one batched
computation (`CriticEnsemble`: weights [N, in, out], torch.baddbmm, one
Adam). The reference is the straightforward alternative: ten separate
nn.Sequential critics (and ten target copies) with ten Adam optimizers,
called one after the other in a Python loop.

All do the same work per update, at RealAnt's sizes (observation 29x4 + 3
past actions = 140, action 8, two hidden layers of 256, batch 256, N=10, M=2):
  sample a batch from the same replay buffer; a' = mu'(s') + clipped noise;
  the target from the min of M=2 random target critics; ten critic
  regressions and optimizer steps; Polyak averaging of all ten targets; and,
  once every 20 critic updates (REDQ's policy delay), an actor step through
  the mean of the ten critics and Polyak averaging of the actor's target.
The batched side is the real `rl_agents.redq.REDQ.update`. Two loops:
`loop` uses the same fused Adam as rl_agents, so `ratio` measures the
batching alone; `loop_default_adam` uses torch.optim.Adam's defaults, as a
plain hand-written version would.

Why the CPU ratio is modest: at these sizes one update is about 1.5 GFLOP
of matrix products, so on a CPU both versions are mostly bound by
arithmetic and batching saves only the per-call overhead of the loop. On a
GPU the loop's hundreds of small kernel launches dominate instead.

The learners are measured in alternating rounds in the same process; each
rate is the median over rounds, so a burst of load from other processes on
the shared CPUs hits all alike. Prints ONE JSON line on stdout (progress on
stderr).
"""
import argparse
import copy
import json
import os
import random
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from rl_agents.base import adam
from rl_agents.checkpoint import seed_everything
from rl_agents.device import pick_device
from rl_agents.networks import DeterministicActor, mlp
from rl_agents.redq import REDQ, REDQConfig
from rl_agents.replay_buffer import ReplayBuffer
from rl_agents.targets import bellman_target, polyak_update

# RealAnt as the training configs have it: 29 values per frame, 4 stacked frames, plus the last 3
# actions (action_history: 3).
OBS_DIM = 29 * 4 + 8 * 3
ACTION_DIM = 8        # eight servos


class LoopREDQ:
    """The reference: REDQ with N separate critics and optimizers, updated one by one in Python."""

    def __init__(self, obs_dim, action_dim, config: REDQConfig, device, fused_adam=True):
        c = self.config = config
        # fused_adam=True: the same Adam kernel as rl_agents, so only the batching differs.
        # False: torch.optim.Adam's defaults, as a plain hand-written version would have.
        adam_ = adam if fused_adam else (lambda params, lr: torch.optim.Adam(params, lr=lr))
        self.device = device
        self.num_updates = 0
        self.actor = DeterministicActor(obs_dim, action_dim, c.hidden_sizes).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critics = [mlp(obs_dim + action_dim, c.hidden_sizes, 1).to(device) for _ in range(c.num_critics)]
        self.critic_targets = [copy.deepcopy(q).requires_grad_(False) for q in self.critics]
        self.actor_optimizer = adam_(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizers = [adam_(q.parameters(), lr=c.critic_lr) for q in self.critics]

    def update(self, buffer, num_updates):
        c = self.config
        for _ in range(num_updates):
            b = buffer.sample(c.batch_size, self.device)
            with torch.no_grad():
                subset = random.sample(range(c.num_critics), c.num_target_critics)
                next_action = self.actor_target(b.next_obs)
                noise = (c.policy_noise * torch.randn_like(next_action)).clamp(-c.noise_clip, c.noise_clip)
                next_sa = torch.cat([b.next_obs, (next_action + noise).clamp(-1.0, 1.0)], -1)
                next_q = torch.stack([self.critic_targets[i](next_sa).squeeze(-1) for i in subset]).min(0).values
                y = bellman_target(b.rewards, b.terminated, next_q, c.gamma)
            sa = torch.cat([b.obs, b.actions], -1)
            for critic, optimizer in zip(self.critics, self.critic_optimizers):
                loss = F.mse_loss(critic(sa).squeeze(-1), y)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
            if (self.num_updates + 1) % c.policy_delay == 0:
                preactivation = self.actor.preactivation(b.obs)
                new_sa = torch.cat([b.obs, torch.tanh(preactivation)], -1)
                for critic in self.critics:
                    critic.requires_grad_(False)
                q_mean = torch.stack([critic(new_sa).squeeze(-1) for critic in self.critics]).mean(0)
                for critic in self.critics:
                    critic.requires_grad_(True)
                actor_loss = -q_mean.mean() + c.preactivation_penalty * preactivation.pow(2).mean()
                self.actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                self.actor_optimizer.step()
                polyak_update(self.actor, self.actor_target, c.tau)
            for critic, target in zip(self.critics, self.critic_targets):
                polyak_update(critic, target, c.tau)
            self.num_updates += 1


def synchronize(device):
    if device.type == 'cuda':
        torch.cuda.synchronize(device)


def rate(learner, buffer, updates, device):
    """Critic updates per second over `updates` updates."""
    synchronize(device)
    start = time.perf_counter()
    learner.update(buffer, updates)
    synchronize(device)
    return updates / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--device', default='auto', help="'auto' (CUDA if available), 'cpu' or 'cuda'")
    parser.add_argument('--updates', type=int, default=None,
                        help='critic updates per round and learner (default: 30 on CPU, 500 on CUDA)')
    parser.add_argument('--rounds', type=int, default=9, help='alternating measurement rounds')
    parser.add_argument('--warmup', type=int, default=20, help='updates of each learner before measuring')
    parser.add_argument('--batch-size', type=int, default=256)
    parser.add_argument('--num-critics', type=int, default=10)
    parser.add_argument('--hidden', type=int, nargs='+', default=[256, 256])
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--threads', type=int, default=None,
                        help="torch's CPU threads (default: torch's own choice, one per core)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    device = pick_device(args.device)
    updates = args.updates or (500 if device.type == 'cuda' else 30)
    seed_everything(args.seed)
    config = REDQConfig(hidden_sizes=tuple(args.hidden), batch_size=args.batch_size, num_critics=args.num_critics)

    buffer = ReplayBuffer(OBS_DIM, ACTION_DIM, capacity=20_000, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    for _ in range(10_000):
        buffer.add(rng.normal(size=OBS_DIM), rng.uniform(-1, 1, ACTION_DIM), rng.normal(),
                   rng.normal(size=OBS_DIM), rng.random() < 0.01)

    learners = {'batched': REDQ(OBS_DIM, ACTION_DIM, config, device=device),
                'loop': LoopREDQ(OBS_DIM, ACTION_DIM, config, device),
                'loop_default_adam': LoopREDQ(OBS_DIM, ACTION_DIM, config, device, fused_adam=False)}
    for learner in learners.values():
        learner.update(buffer, args.warmup)
    rates = {name: [] for name in learners}
    for _ in tqdm(range(args.rounds), desc='rounds', file=sys.stderr):
        for name, learner in learners.items():
            rates[name].append(rate(learner, buffer, updates, device))

    batched, loop = statistics.median(rates['batched']), statistics.median(rates['loop'])
    loop_default_adam = statistics.median(rates['loop_default_adam'])
    print(json.dumps({
        'bench': 'learner_throughput',
        'device': torch.cuda.get_device_name(device) if device.type == 'cuda' else 'cpu',
        'batched_updates_per_s': round(batched, 1),
        'loop_updates_per_s': round(loop, 1),
        'ratio': round(batched / loop, 2),
        'loop_default_adam_updates_per_s': round(loop_default_adam, 1),
        'ratio_vs_default_adam_loop': round(batched / loop_default_adam, 2),
        'batched_ms_per_update': round(1000 / batched, 2),
        'loop_ms_per_update': round(1000 / loop, 2),
        'batched_rounds': [round(r, 1) for r in rates['batched']],
        'loop_rounds': [round(r, 1) for r in rates['loop']],
        'loop_default_adam_rounds': [round(r, 1) for r in rates['loop_default_adam']],
        'updates_per_round': updates, 'rounds': args.rounds,
        'num_critics': config.num_critics, 'num_target_critics': config.num_target_critics,
        'hidden_sizes': list(config.hidden_sizes), 'batch_size': config.batch_size,
        'obs_dim': OBS_DIM, 'action_dim': ACTION_DIM, 'policy_delay': config.policy_delay,
        'torch': torch.__version__, 'torch_threads': torch.get_num_threads(), 'cpus': os.cpu_count(),
    }))


if __name__ == '__main__':
    main()
