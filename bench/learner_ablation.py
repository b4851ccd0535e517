"""Ablation: which learner settings let the actor learn RealAnt's stand, in minutes instead of hours.

NOT the learning benchmark (bench/learning.py runs the real graph). This loop drives the PyBullet
RealAnt directly, without the camera: observations are built from the simulator's ground truth with
the observation spec's own frame layout, the same 0.1 s observation latency as the training graph,
the servo driver's per-step goal ramp, and the task's own reward and termination functions. Without
rendering and ArUco an episode of TD3 costs seconds, so settings can be compared side by side. What
it found goes to the graph through rl_agents' defaults, and the graph's benchmark says whether it held.

Variants (each a dict of hyperparameters for the agent):
    defaults                  observation normalisation and the pre-tanh penalty (the library's defaults)
    no_normalization          raw observations
    no_preactivation_penalty  the actor climbs Q alone (TD3/REDQ)
    neither                   both off: the learner as it was before 2026-12-14

    tools/with_env python bench/learner_ablation.py --algo td3 --episodes 50 --seeds 0 1

Prints one JSON line: per variant and seed the mean return of the last 10 episodes, how many episodes
flipped, and the fraction of action values beyond ±0.95 in those last episodes (a uniform random
policy has 0.05; a saturated actor 0.6 to 1.0); with --reference-poses also the returns of holding
constant poses, which place the learnt returns between "random" and "as good as it gets".
"""
import argparse
import collections
import json
import platform
import time

import numpy as np
import torch
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import JointState
from tqdm import tqdm

from realant_bringup import robot_spec, tasks
from realant_bringup.observation_spec import action_to_joint_targets, frame_vector
from realant_bringup.servo_driver_node import GoalRamp
from rl_agents import make_agent
from rl_agents.learner_node import saturated_fraction
from rl_agents.replay_buffer import ReplayBuffer
from sim_bridge.realant_world import RealAntWorld

VARIANTS = {
    'defaults': {},
    'no_normalization': {'normalize_observations': False},
    'no_preactivation_penalty': {'preactivation_penalty': 0.0},
    'neither': {'normalize_observations': False, 'preactivation_penalty': 0.0},
}
STEPS_PER_EPISODE = 200
WARMUP_EPISODES = 10
LAST = 10


def ground_truth_frame(world: RealAntWorld) -> np.ndarray:
    """The observation spec's 29 values of this instant, from the simulator's ground truth."""
    position, quaternion, linear, angular = world.torso_pose()
    joint_position, joint_velocity, _ = world.joint_state()
    pose, twist, joints = PoseStamped(), TwistStamped(), JointState()
    (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) = map(float, position)
    (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z,
     pose.pose.orientation.w) = map(float, quaternion)
    (twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z) = map(float, linear)
    (twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z) = map(float, angular)
    joints.header.stamp = Time()
    joints.name = list(robot_spec.JOINT_NAMES)
    joints.position, joints.velocity = joint_position.tolist(), joint_velocity.tolist()
    return frame_vector(pose, twist, joints).astype(np.float32)


def task_start_pose(task) -> np.ndarray:
    return np.radians(tasks.TASK_START_POSES_DEG[task]) if task in tasks.TASK_START_POSES_DEG \
        else robot_spec.NEUTRAL_POSE


def start_episode(world: RealAntWorld, start_pose) -> GoalRamp:
    """The monitor's reset sequence (neutral pose, then the task's start pose) and a fresh goal ramp
    at the servo driver's step limit (0.3 rad per control period)."""
    world.reset(joint_angles=robot_spec.NEUTRAL_POSE)
    world.step(0.3)
    world.reset(joint_angles=start_pose)
    world.step(0.5)
    ramp = GoalRamp(0.3, robot_spec.CONTROL_PERIOD_S)
    ramp.start_at(start_pose)
    return ramp


def run(task, algo, variant, seed, episodes, latency_steps, frames=4, height_noise_m=0.0, velocity_noise=0.0):
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    world = RealAntWorld()
    settings = tasks.TaskSettings(task=task)
    start_pose = task_start_pose(task)
    scale = tasks.LEARNING_REWARD_SCALE[task]
    obs_dim = frames * len(ground_truth_frame(world))

    def observed_frame():
        # Optionally the estimator's error, roughly: Gaussian noise on the torso height (which the
        # reward then also sees) and on the linear and angular velocities.
        frame = ground_truth_frame(world)
        if height_noise_m or velocity_noise:
            frame[3] += rng.normal(0.0, height_noise_m)
            frame[0:3] += rng.normal(0.0, velocity_noise, 3)
            frame[4:7] += rng.normal(0.0, velocity_noise, 3)
        return frame
    agent = make_agent(algo, obs_dim, robot_spec.NUM_JOINTS, VARIANTS[variant], device='cpu')
    buffer = ReplayBuffer(obs_dim, robot_spec.NUM_JOINTS, 100_000, seed=seed)
    records = []
    try:
        for episode in range(episodes):
            ramp = start_episode(world, start_pose)
            seen = collections.deque([observed_frame()] * (latency_steps + 1), maxlen=latency_steps + 1)
            stack = collections.deque([seen[0]] * frames, maxlen=frames)
            obs = np.concatenate(stack)
            total, actions, terminated = 0.0, [], False
            for step in range(STEPS_PER_EPISODE):
                action = (rng.uniform(-1, 1, robot_spec.NUM_JOINTS) if episode < WARMUP_EPISODES
                          else agent.act(obs))
                actions.append(action)
                world.set_joint_goals(ramp.move_towards(action_to_joint_targets(action), world.sim_time))
                world.step(robot_spec.CONTROL_PERIOD_S)
                seen.append(observed_frame())             # the learner sees the oldest: latency
                stack.appendleft(seen[0])
                next_obs = np.concatenate(stack)
                position, quaternion, linear, _ = world.torso_pose()
                position = np.array([position[0], position[1], seen[-1][3]])   # the observed height
                reward = tasks.reward(settings, position, quaternion, linear)
                reason = tasks.end_reason(settings, position, quaternion)
                terminated = reason in tasks.TERMINAL_REASONS
                if terminated:
                    reward += tasks.termination_reward(settings, STEPS_PER_EPISODE - step - 1)
                total += reward
                buffer.add(obs, action, reward * scale, next_obs, terminated)
                obs = next_obs
                if reason:
                    break
            if episode >= WARMUP_EPISODES - 1:      # train between episodes, from the last warm-up on
                agent.update(buffer, (step + 1) * agent.updates_per_env_step)
            records.append({'return': total, 'flipped': terminated, 'saturated': saturated_fraction(actions)})
    finally:
        world.close()
    last = records[-LAST:]
    return {'task': task, 'algo': algo, 'variant': variant, 'seed': seed,
            'last10_mean_return': round(float(np.mean([r['return'] for r in last])), 5),
            'flipped_episodes': int(sum(r['flipped'] for r in records[WARMUP_EPISODES:])),
            'last10_saturated_fraction': round(float(np.mean([r['saturated'] for r in last])), 3),
            'returns': [round(r['return'], 5) for r in records]}


def constant_pose_returns(task, ankles_deg=(50, 60, 65, 70, 75, 80, 90, 100)):
    """Reference points: the return of holding one pose (hips 0°, all ankles at one angle) from the start."""
    world = RealAntWorld()
    settings = tasks.TaskSettings(task=task)
    start_pose = task_start_pose(task)
    returns = {}
    try:
        for ankle in ankles_deg:
            ramp = start_episode(world, start_pose)
            target = np.radians([0.0, ankle] * robot_spec.NUM_LEGS)
            total = 0.0
            for _ in range(STEPS_PER_EPISODE):
                world.set_joint_goals(ramp.move_towards(target, world.sim_time))
                world.step(robot_spec.CONTROL_PERIOD_S)
                position, quaternion, linear, _ = world.torso_pose()
                total += tasks.reward(settings, position, quaternion, linear)
            returns[f'ankles_{ankle}deg'] = round(total, 5)
    finally:
        world.close()
    return returns


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='stand', choices=tasks.TASKS)
    parser.add_argument('--algo', default='td3', choices=['td3', 'redq'])
    parser.add_argument('--variants', nargs='+', default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument('--seeds', nargs='+', type=int, default=[0])
    parser.add_argument('--episodes', type=int, default=50)
    parser.add_argument('--observation-latency-s', type=float, default=0.1)
    parser.add_argument('--height-noise-m', type=float, default=0.0,
                        help='std of noise on the observed (and rewarded) torso height; the graph\'s estimator: ~0.0032')
    parser.add_argument('--velocity-noise', type=float, default=0.0,
                        help='std of noise on the observed linear (m/s) and angular (rad/s) velocities')
    parser.add_argument('--reference-poses', action='store_true',
                        help='also report the returns of holding constant poses (reference points)')
    args = parser.parse_args()
    torch.set_num_threads(1)
    latency_steps = int(round(args.observation_latency_s / robot_spec.CONTROL_PERIOD_S))
    started = time.time()
    results = []
    jobs = [(v, s) for s in args.seeds for v in args.variants]
    for variant, seed in tqdm(jobs, desc='runs', unit='run'):
        results.append(run(args.task, args.algo, variant, seed, args.episodes, latency_steps,
                           height_noise_m=args.height_noise_m, velocity_noise=args.velocity_noise))
    print(json.dumps({'bench': 'learner_ablation', 'task': args.task, 'algo': args.algo,
                      'episodes': args.episodes, 'observation_latency_s': args.observation_latency_s,
                      'height_noise_m': args.height_noise_m, 'velocity_noise': args.velocity_noise,
                      'machine': f'{platform.machine()}, {torch.get_num_threads()} torch thread',
                      'date': time.strftime('%Y-%m-%d'), 'wall_s': round(time.time() - started),
                      'results': results,
                      'constant_pose_returns': constant_pose_returns(args.task) if args.reference_poses else None}))


if __name__ == '__main__':
    main()
