"""Tests of the robot-agnostic RL algorithms in rl_agents (no ROS involved).

- REDQ, TD3 and SAC each learn a small continuous-control task (a 2-D point
  mass steered to the origin, a Gymnasium Env under a TimeLimit) within a
  few seconds: the deterministic policy's return must rise from about -35
  to near the optimum (-3.5); a policy that stays put scores about -32.
- The replay buffer and checkpoints round-trip exactly: a resumed run
  produces bit-identical parameters to an uninterrupted one.
- The Bellman target bootstraps through truncations but not terminations.
- The batched critic ensemble equals N separate critics, in values and gradients.

Networks are small (64x64) and torch runs on one thread: on the shared
2-core machine, small matrix products are faster without thread hand-offs.
"""
import copy
import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from torch import nn

from rl_agents import AGENTS, make_agent
from rl_agents.checkpoint import load_latest, save_checkpoint, seed_everything
from rl_agents.device import pick_device
from rl_agents.networks import CriticEnsemble, SquashedGaussianActor
from rl_agents.n_step import NStepReturns
from rl_agents.normalization import ObservationNormalizer
from rl_agents.replay_buffer import ReplayBatch, ReplayBuffer
from rl_agents.targets import bellman_target, polyak_update

SMALL = {'hidden_sizes': (64, 64), 'batch_size': 128}
# Test-sized settings. SAC starts at alpha 0.2 (the SAC paper's fixed value) because the
# default 1.0 takes longer than this budget to shrink for rewards of size ~1. REDQ runs at an
# update-to-data ratio of 2 (its default is 20) to fit the time budget.
TEST_CONFIGS = {
    'td3': dict(SMALL),
    'sac': dict(SMALL, initial_alpha=0.2),
    'redq': dict(SMALL, utd_ratio=2, policy_delay=2),
}
OPTIMAL_RETURN = -3.5       # straight to the origin at full speed, on the evaluation starts
STAY_PUT_RETURN = -32.5     # action 0 throughout, on the same starts


@pytest.fixture(autouse=True, scope='module')
def one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


class PointMassEnv(gym.Env):
    """A point in the plane, action = velocity (0.1 per step at most), reward = -distance to the origin.

    The episode terminates when the point is within 0.1 of the origin (no more
    penalty: a real terminal state); the TimeLimit wrapper truncates it after
    40 steps (not terminal: the Bellman target must keep bootstrapping).
    """

    def __init__(self):
        self.observation_space = spaces.Box(-1.5, 1.5, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.position = np.zeros(2, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        return self.position.copy(), {}

    def step(self, action):
        self.position = np.clip(self.position + 0.1 * np.clip(action, -1.0, 1.0), -1.5, 1.5).astype(np.float32)
        distance = float(np.linalg.norm(self.position))
        return self.position.copy(), -distance, distance < 0.1, False, {}


def make_env():
    return TimeLimit(PointMassEnv(), max_episode_steps=40)


def evaluate(agent, episodes=10):
    """Mean return of the deterministic policy from ten fixed start positions."""
    env = make_env()
    total = 0.0
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total += reward
            done = terminated or truncated
    return total / episodes


def collect_and_learn(agent, buffer, env, obs, steps, random_steps=0):
    """The Gymnasium loop: act, store (terminated only), reset on either flag, update at the agent's UTD."""
    for t in range(steps):
        action = env.action_space.sample() if t < random_steps else agent.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if t >= random_steps:
            agent.update(buffer, agent.updates_per_env_step)
    return obs


@pytest.mark.parametrize('name', ['redq', 'td3', 'sac'])
def test_algorithm_learns_point_mass(name):
    seed_everything(0)
    env = make_env()
    env.action_space.seed(0)
    agent = make_agent(name, 2, 2, TEST_CONFIGS[name], device='cpu')
    buffer = ReplayBuffer(2, 2, capacity=2000, seed=0)
    before = evaluate(agent)
    obs, _ = env.reset(seed=0)
    collect_and_learn(agent, buffer, env, obs, steps=1500, random_steps=400)
    after = evaluate(agent)
    # Over six seeds the learned returns were -3.3 to -8.8 (TD3), -4.6 to -6.1 (SAC), -3.5 (REDQ);
    # before training -29 to -43. A broken target or actor loss stays near -30 or worse.
    assert after > -12.0, f'{name}: return {after:.1f} after training (before {before:.1f}, optimum {OPTIMAL_RETURN})'
    assert after - before > 15.0, f'{name}: return only rose from {before:.1f} to {after:.1f}'


# --- Bellman target: termination vs truncation ---------------------------------------------------

def test_bellman_target_bootstraps_only_without_termination():
    rewards = torch.tensor([1.0, 1.0])
    terminated = torch.tensor([1.0, 0.0])
    next_value = torch.tensor([5.0, 5.0])
    assert torch.equal(bellman_target(rewards, terminated, next_value, 0.9), torch.tensor([1.0, 1.0 + 0.9 * 5.0]))


def test_bellman_target_discounts_an_n_step_bootstrap_by_gamma_to_the_m():
    rewards, terminated, next_value = torch.tensor([1.0, 1.0, 1.0]), torch.tensor([0.0, 0.0, 1.0]), torch.tensor([5.0] * 3)
    y = bellman_target(rewards, terminated, next_value, 0.9, steps=torch.tensor([1.0, 3.0, 3.0]))
    assert y == pytest.approx(torch.tensor([1.0 + 0.9 * 5.0, 1.0 + 0.9 ** 3 * 5.0, 1.0]))


def test_n_step_returns_sum_discounted_rewards_and_close_every_window_at_the_end():
    returns = NStepReturns(3, 0.5)
    obs = [np.full(2, float(k)) for k in range(8)]    # s_k = [k, k]
    emitted = []
    for k in range(4):                                 # rewards 1, 2, 3, 4
        emitted += returns.add(obs[k], np.array([k]), k + 1.0, obs[k + 1], False)
    # After 4 steps, windows starting at s_0 and s_1 are complete: 1 + 0.5·2 + 0.25·3, 2 + 0.5·3 + 0.25·4.
    assert [(t.obs[0], t.reward, t.next_obs[0], t.steps, t.terminated) for t in emitted] == [
        (0.0, 2.75, 3.0, 3, False), (1.0, 4.5, 4.0, 3, False)]
    # A truncation: the open windows (s_2, s_3) bootstrap from the last state with fewer steps.
    tail = returns.truncate(obs[4])
    assert [(t.obs[0], t.reward, t.next_obs[0], t.steps, t.terminated) for t in tail] == [
        (2.0, 3.0 + 0.5 * 4.0, 4.0, 2, False), (3.0, 4.0, 4.0, 1, False)]
    # A termination closes every open window, none of them bootstrapping.
    returns.add(obs[0], np.array([0]), 1.0, obs[1], False)
    last = returns.add(obs[1], np.array([1]), -10.0, obs[2], True)
    assert [(t.obs[0], t.reward, t.steps, t.terminated) for t in last] == [(0.0, 1.0 - 5.0, 2, True), (1.0, -10.0, 1, True)]
    # n = 1 passes transitions through unchanged.
    single = NStepReturns(1, 0.99).add(obs[0], np.array([0]), 7.0, obs[1], False)
    assert [(t.reward, t.steps) for t in single] == [(7.0, 1)]
    with pytest.raises(ValueError, match='at least 1'):
        NStepReturns(0, 0.99)


def _twin_batch(obs_dim=3, action_dim=2):
    """The same transition twice: row 0 terminated, row 1 truncated (stored with terminated=0)."""
    generator = torch.Generator().manual_seed(3)
    obs = torch.randn(1, obs_dim, generator=generator).repeat(2, 1)
    actions = torch.rand(1, action_dim, generator=generator).repeat(2, 1) * 2 - 1
    next_obs = torch.randn(1, obs_dim, generator=generator).repeat(2, 1)
    return ReplayBatch(obs, actions, torch.tensor([0.7, 0.7]), next_obs, torch.tensor([1.0, 0.0]))


@pytest.mark.parametrize('name', ['td3', 'redq'])
def test_td3_target_terminated_vs_truncated(name):
    agent = make_agent(name, 3, 2, dict(SMALL, policy_noise=0.0), device='cpu')
    batch = _twin_batch()
    torch.manual_seed(11)
    y = agent.compute_critic_target(batch)
    # The expected value, drawing REDQ's random subset of M target critics in the same order.
    torch.manual_seed(11)
    with torch.no_grad():
        members = None
        if name == 'redq':
            members = torch.randperm(agent.config.num_critics)[:agent.config.num_target_critics]
        next_q = agent.critic_target(batch.next_obs, agent.actor_target(batch.next_obs),
                                     members=members).min(dim=0).values
    assert y[0] == pytest.approx(0.7, abs=1e-7)                        # terminal: no future
    assert y[1] == pytest.approx(0.7 + 0.99 * next_q[1].item(), rel=1e-6)   # truncated: bootstraps
    assert abs(next_q[1].item()) > 1e-3


def test_observation_normalizer_standardises_and_clips():
    normalizer = ObservationNormalizer(2, clip=5.0, eps=0.0)
    obs = torch.tensor([[0.12, 3.0], [0.5, -40.0]])
    assert torch.equal(normalizer(obs), obs)                # identity until fitted
    data = np.array([[0.11, -2.0], [0.13, 2.0]] * 50)      # mean (0.12, 0), std (0.01, 2)
    normalizer.fit(data)
    assert normalizer(obs).numpy() == pytest.approx(np.array([[0.0, 1.5], [5.0, -5.0]]), abs=1e-5)
    with pytest.raises(ValueError, match='3 values'):
        ObservationNormalizer(3).fit(data)


@pytest.mark.parametrize('name', sorted(AGENTS))
def test_agent_fits_normaliser_on_first_update_and_saves_it(name):
    agent = make_agent(name, 4, 2, TEST_CONFIGS[name], device='cpu')
    buffer = ReplayBuffer(4, 2, 1000, seed=0)
    _fill(buffer, 300, seed=1)
    buffer.obs[:300] = buffer.obs[:300] * [1.0, 0.01, 100.0, 1.0] + [0.0, 0.12, 5.0, 0.0]
    agent.update(buffer, 1)
    assert bool(agent.obs_normalizer.fitted)
    assert agent.obs_normalizer.mean.numpy() == pytest.approx(buffer.obs[:300].mean(axis=0), rel=1e-4, abs=1e-6)
    assert agent.obs_normalizer.std.numpy() == pytest.approx(buffer.obs[:300].std(axis=0), rel=1e-4)
    fitted_mean = agent.obs_normalizer.mean.clone()
    _fill(buffer, 300, seed=2)                              # new data does not move frozen statistics
    agent.update(buffer, 1)
    assert torch.equal(agent.obs_normalizer.mean, fitted_mean)
    restored = make_agent(name, 4, 2, TEST_CONFIGS[name], device='cpu')
    restored.load_state_dict(agent.state_dict())
    obs = buffer.obs[:5]
    assert restored.act(obs, deterministic=True) == pytest.approx(agent.act(obs, deterministic=True))
    off = make_agent(name, 4, 2, dict(TEST_CONFIGS[name], normalize_observations=False), device='cpu')
    off.update(buffer, 1)
    assert not bool(off.obs_normalizer.fitted)


@pytest.mark.parametrize('penalty', [0.0, 0.01])
def test_preactivation_penalty_frees_a_saturated_actor(penalty):
    """A deterministic actor pushed to the corners of the action cube stays there without the
    penalty (tanh's gradient vanishes) and comes back inside with it; the critic (frozen, no
    preference between actions) cannot be what moves it."""
    torch.manual_seed(0)
    agent = make_agent('td3', 3, 2, dict(SMALL, preactivation_penalty=penalty), device='cpu')
    with torch.no_grad():
        agent.actor.net[-1].bias.fill_(6.0)                  # tanh(6) = 0.99998: saturated
        agent.critic.layers[0].weight[:, 3:, :].zero_()      # Q independent of the action
    obs = torch.randn(256, 3)
    batch = ReplayBatch(obs, torch.zeros(256, 2), torch.zeros(256), obs, torch.zeros(256))
    before = agent.actor(obs).abs().mean().item()
    for _ in range(300):
        metrics = agent._update_actor(batch)
    after = agent.actor(obs).abs().mean().item()
    assert before > 0.99
    if penalty == 0.0:
        assert after > 0.99
    else:
        assert after < 0.9
        assert metrics['actor_preactivation_size'].item() < 6.0 ** 2


@pytest.mark.parametrize('name', ['sac'])
def test_soft_target_terminated_vs_truncated(name):
    agent = make_agent(name, 3, 2, SMALL, device='cpu')
    batch = _twin_batch()
    torch.manual_seed(11)
    y = agent.compute_critic_target(batch)
    # The expected value, drawing the same random numbers in the same order as the agent.
    torch.manual_seed(11)
    with torch.no_grad():
        next_action, next_log_prob = agent.actor(batch.next_obs)
        next_q = agent.critic_target(batch.next_obs, next_action).min(dim=0).values
        next_value = next_q - agent.temperature.alpha * next_log_prob
    assert y[0] == pytest.approx(0.7, abs=1e-7)
    assert y[1] == pytest.approx(0.7 + 0.99 * next_value[1].item(), rel=1e-6)
    assert abs(next_value[1].item()) > 1e-3


# --- networks ------------------------------------------------------------------------------------

def test_batched_ensemble_matches_separate_critics():
    torch.manual_seed(0)
    ensemble = CriticEnsemble(10, obs_dim=116, action_dim=8, hidden_sizes=(32, 32))
    obs, action = torch.randn(64, 116), torch.rand(64, 8) * 2 - 1
    separate = [ensemble.member(i) for i in range(10)]

    batched_q = ensemble(obs, action)
    separate_outputs = [critic(torch.cat([obs, action], -1)).squeeze(-1) for critic in separate]
    separate_q = torch.stack(separate_outputs).detach()
    assert batched_q.shape == (10, 64)
    torch.testing.assert_close(batched_q, separate_q, rtol=1e-5, atol=1e-5)
    # The members are different networks, not one network ten times.
    assert (batched_q.std(dim=0) > 1e-3).all()

    # Gradients: the sum of member losses gives each member exactly its own loss's gradient.
    target = torch.randn(64)
    ((batched_q - target) ** 2).mean(dim=1).sum().backward()
    for i, critic in enumerate(separate):
        ((separate_outputs[i] - target) ** 2).mean().backward()
        torch.testing.assert_close(ensemble.layers[0].weight.grad[i], critic[0].weight.grad.T, rtol=1e-4, atol=1e-6)

    # Evaluating a subset gives those members' values.
    members = torch.tensor([7, 2])
    torch.testing.assert_close(ensemble(obs, action, members=members), separate_q[members],
                               rtol=1e-5, atol=1e-5)


def test_squashed_gaussian_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = SquashedGaussianActor(4, 3, hidden_sizes=(16, 16))
    obs = torch.randn(32, 4)
    torch.manual_seed(5)
    action, log_prob = actor(obs)
    with torch.no_grad():
        features = torch.relu(actor.trunk(obs))
        mean, log_std = actor.mean_head(features), actor.log_std_head(features).clamp(-20, 2)
    torch.manual_seed(5)
    u = mean + log_std.exp() * torch.randn_like(mean)
    reference = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()])
    torch.testing.assert_close(action, torch.tanh(u))
    torch.testing.assert_close(log_prob, reference.log_prob(torch.tanh(u)).sum(-1), rtol=1e-4, atol=1e-4)


def test_polyak_update():
    online, target = nn.Linear(3, 2), nn.Linear(3, 2)
    before = target.weight.detach().clone()
    polyak_update(online, target, 0.25)
    torch.testing.assert_close(target.weight, 0.75 * before + 0.25 * online.weight.detach())
    polyak_update(online, target, 1.0)
    torch.testing.assert_close(target.weight, online.weight.detach())


# --- interface -----------------------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(AGENTS))
def test_act_returns_bounded_actions(name):
    agent = make_agent(name, 5, 3, SMALL, device='cpu')
    obs = np.random.default_rng(0).normal(size=(7, 5)) * 100.0
    for deterministic in (True, False):
        batch = agent.act(obs, deterministic=deterministic)
        single = agent.act(obs[0], deterministic=deterministic)
        assert batch.shape == (7, 3) and single.shape == (3,)
        assert np.all(np.abs(batch) <= 1.0) and batch.dtype == np.float32
    with pytest.raises(ValueError, match=r'\(5,\)'):
        agent.act(np.zeros(4))
    with pytest.raises(ValueError, match='NaN'):
        agent.act(np.full(5, np.nan))


def test_pick_device():
    assert pick_device('auto').type == ('cuda' if torch.cuda.is_available() else 'cpu')
    assert pick_device('cpu') == torch.device('cpu')
    if torch.cuda.is_available():
        assert pick_device('cuda').type == 'cuda'
    else:
        with pytest.raises(ValueError, match='no CUDA device'):
            pick_device('cuda')
    with pytest.raises(ValueError, match='not supported'):
        pick_device('meta')


def test_make_agent_settings():
    agent = make_agent('redq', 116, 8, {'hidden_sizes': [32, 32], 'utd_ratio': 5}, device='cpu')
    assert agent.config.hidden_sizes == (32, 32)
    assert agent.updates_per_env_step == 5 and agent.config.num_critics == 10
    assert make_agent('sac', 116, 8, device='cpu').target_entropy == -8.0
    assert make_agent('td3', 4, 2, device='cpu').updates_per_env_step == 1
    with pytest.raises(ValueError, match='learning_rate'):
        make_agent('sac', 4, 2, {'learning_rate': 1e-3})
    with pytest.raises(ValueError, match='ppo'):
        make_agent('ppo', 4, 2)


# --- replay buffer and checkpoints ---------------------------------------------------------------

def _fill(buffer, n, seed):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        buffer.add(rng.normal(size=buffer.obs_shape), rng.uniform(-1, 1, buffer.action_dim),
                   rng.normal(), rng.normal(size=buffer.obs_shape), rng.random() < 0.1)


def test_replay_buffer_ring_and_round_trip(tmp_path):
    buffer = ReplayBuffer(3, 2, capacity=50, seed=1)
    _fill(buffer, 70, seed=0)                      # wraps around: the 20 oldest are overwritten
    assert len(buffer) == 50 and buffer.position == 20
    buffer.save(tmp_path / 'buffer.npz')
    assert [p.name for p in tmp_path.iterdir()] == ['buffer.npz']

    restored = ReplayBuffer(3, 2, capacity=50, seed=999)
    restored.load(tmp_path / 'buffer.npz')
    assert (restored.size, restored.position) == (50, 20)
    for a, b in zip(buffer.sample(32), restored.sample(32)):   # same RNG state: same draws
        assert torch.equal(a, b)
    # Both continue identically: the next add overwrites the same slot.
    _fill(buffer, 1, seed=5)
    _fill(restored, 1, seed=5)
    assert np.array_equal(buffer.obs, restored.obs) and buffer.position == restored.position == 21

    with pytest.raises(ValueError, match='capacity'):
        ReplayBuffer(3, 2, capacity=60).load(tmp_path / 'buffer.npz')
    # The number of rewards each transition sums travels with it; a file from before it existed
    # loads as one-step transitions.
    buffer.add([0, 0, 0], [0, 0], 1.0, [0, 0, 0], False, steps=3)
    assert buffer.steps[buffer.position - 1] == 3 and buffer.sample(4).steps.shape == (4,)
    buffer.save(tmp_path / 'with_steps.npz')
    restored.load(tmp_path / 'with_steps.npz')
    assert restored.steps[buffer.position - 1] == 3
    with np.load(tmp_path / 'buffer.npz') as data:
        np.savez(tmp_path / 'old.npz', **{k: data[k] for k in data.files if k != 'steps'})
    restored.load(tmp_path / 'old.npz')
    assert np.all(restored.steps == 1)
    with pytest.raises(ValueError, match='at least one reward'):
        buffer.add([0, 0, 0], [0, 0], 1.0, [0, 0, 0], False, steps=0)
    with pytest.raises(ValueError, match='NaN'):
        buffer.add([np.nan, 0, 0], [0, 0], 0.0, [0, 0, 0], False)


def test_replay_buffer_save_is_atomic(tmp_path, monkeypatch):
    buffer = ReplayBuffer(2, 1, capacity=10, seed=0)
    _fill(buffer, 4, seed=0)
    buffer.save(tmp_path / 'buffer.npz')
    good = (tmp_path / 'buffer.npz').read_bytes()

    def crash(*args, **kwargs):
        raise OSError('disk full')
    _fill(buffer, 4, seed=1)
    monkeypatch.setattr(np, 'savez', crash)
    with pytest.raises(OSError):
        buffer.save(tmp_path / 'buffer.npz')
    assert (tmp_path / 'buffer.npz').read_bytes() == good         # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ['buffer.npz']  # no temporary file left


@pytest.mark.parametrize('name', ['redq', 'td3', 'sac'])
def test_resumed_training_matches_uninterrupted(name, tmp_path):
    config = dict(SMALL, hidden_sizes=(32, 32), batch_size=32)
    if name == 'redq':
        config.update(utd_ratio=3, policy_delay=3)

    def fresh(seed):
        seed_everything(seed)
        env = make_env()
        env.action_space.seed(seed)
        return make_agent(name, 2, 2, config, device='cpu'), ReplayBuffer(2, 2, 500, seed=seed), env

    agent, buffer, env = fresh(0)
    obs, _ = env.reset(seed=0)
    obs = collect_and_learn(agent, buffer, env, obs, steps=40, random_steps=20)
    save_checkpoint(tmp_path, agent, buffer, {'episode': 3, 'env_steps': 40})
    env_at_checkpoint, obs_at_checkpoint = copy.deepcopy(env), obs.copy()   # the world is not checkpointed
    collect_and_learn(agent, buffer, env, obs, steps=10)
    uninterrupted = {k: v.clone() for k, v in agent.critic.state_dict().items()}
    uninterrupted.update({f'actor.{k}': v.clone() for k, v in agent.actor.state_dict().items()})

    # A new process would build everything afresh (here from another seed) and then restore.
    resumed_agent, resumed_buffer, _ = fresh(123)
    checkpoint = load_latest(tmp_path)
    assert checkpoint.algorithm == name
    counters = checkpoint.restore(resumed_agent, resumed_buffer)
    assert counters == {'episode': 3, 'env_steps': 40}
    assert resumed_agent.num_updates == (20 * resumed_agent.updates_per_env_step)
    collect_and_learn(resumed_agent, resumed_buffer, env_at_checkpoint, obs_at_checkpoint, steps=10)
    resumed = dict(resumed_agent.critic.state_dict())
    resumed.update({f'actor.{k}': v for k, v in resumed_agent.actor.state_dict().items()})
    for key, value in uninterrupted.items():
        assert torch.equal(value, resumed[key]), f'{key} differs after resuming'
    assert resumed_agent.num_updates == agent.num_updates
    if name == 'sac':
        assert torch.equal(resumed_agent.temperature.log_alpha, agent.temperature.log_alpha)


def test_checkpoints_keep_the_newest(tmp_path):
    assert load_latest(tmp_path) is None
    agent = make_agent('td3', 2, 2, SMALL, device='cpu')
    buffer = ReplayBuffer(2, 2, 20, seed=0)
    _fill(buffer, 5, seed=0)
    (tmp_path / 'checkpoints' / '.tmp_crashed').mkdir(parents=True)   # a save that died midway
    for episode in range(1, 4):
        path = save_checkpoint(tmp_path, agent, buffer, {'episode': episode}, keep=2)
    assert sorted(p.name for p in (tmp_path / 'checkpoints').iterdir()) == ['ckpt_000002', 'ckpt_000003']
    assert path.name == 'ckpt_000003'
    assert load_latest(tmp_path).counters == {'episode': 3}
    assert json.loads((path / 'counters.json').read_text())['algorithm'] == 'td3'
    with pytest.raises(ValueError, match='sac'):
        make_agent('sac', 2, 2, SMALL, device='cpu').load_state_dict(load_latest(tmp_path).agent_state)


def test_configs_are_documented_dataclasses():
    for name, (_, config_cls) in AGENTS.items():
        config = config_cls()
        assert dataclasses.is_dataclass(config)
        assert (config.hidden_sizes, config.gamma, config.tau, config.batch_size) == ((256, 256), 0.99, 0.005, 256)
    redq = AGENTS['redq'][1]()
    assert (redq.num_critics, redq.num_target_critics, redq.utd_ratio) == (10, 2, 20)
