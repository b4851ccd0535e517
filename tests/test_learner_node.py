"""The learner node as a process, driven by a scripted monitor and perception over DDS."""
import json
import math

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64

from conftest import spin_until
from graph_common.episode_status import EpisodeStep
from realant_bringup import robot_spec


class ScriptedRobot:
    def __init__(self, node, executor):
        self.node, self.executor = node, executor
        reliable = QoSProfile(depth=50)
        self.pose_pub = node.create_publisher(PoseStamped, '/realant/pose', reliable)
        self.twist_pub = node.create_publisher(TwistStamped, '/realant/twist', reliable)
        self.joints_pub = node.create_publisher(JointState, '/realant/joint_states', reliable)
        self.status_pub = node.create_publisher(DiagnosticArray, '/realant/episode_status', reliable)
        self.commands, self.requests = [], []
        node.create_subscription(Float64MultiArray, '/realant/joint_commands',
                                 lambda m: self.commands.append(list(m.data)), reliable)
        node.create_subscription(Int64, '/realant/learner/next_episode', lambda m: self.requests.append(m.data),
                                 QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.time = 10.0

    def wait(self, predicate, timeout=20.0):
        return spin_until(self.executor, predicate, timeout)

    def observe(self, z=0.12):
        """Publish one step's pose, twist and joint states; return its stamp."""
        self.time += 0.05
        stamp = rclpy.time.Time(seconds=self.time).to_msg()
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, 'arena'
        pose.pose.position.x, pose.pose.position.z, pose.pose.orientation.w = 0.3, z, 1.0
        twist = TwistStamped()
        twist.header = pose.header
        joints = JointState(name=list(robot_spec.JOINT_NAMES), position=list(robot_spec.NEUTRAL_POSE),
                            velocity=[0.0] * 8)
        joints.header.stamp = stamp
        for publisher, message in ((self.pose_pub, pose), (self.twist_pub, twist), (self.joints_pub, joints)):
            publisher.publish(message)
        return stamp

    def step(self, episode, step, stamp, reward=-0.01, **flags):
        message = EpisodeStep(episode, step, reward, reward * step, labels={'task': 'stand'}, **flags)
        self.status_pub.publish(message.to_message(stamp))


def start_learner(rclpy_context, node_processes, run_dir, *parameters, hyperparameters=''):
    """A TD3 learner process (tiny networks, 2 episodes, 1 of them warm-up) and a scripted robot for it."""
    proc = node_processes.start(
        'rl_agents', 'learner', '-p', 'algorithm:=td3', '-p', 'episodes:=2', '-p', 'warmup_episodes:=1',
        '-p', f'run_dir:={run_dir}', '-p', 'max_updates_per_episode:=5',
        '-p', f'hyperparameters:="{{hidden_sizes: [16, 16], batch_size: 2{hyperparameters}}}"', *parameters,
        namespace='/realant')
    node = rclpy.create_node('scripted_robot', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    scripted = ScriptedRobot(node, executor)
    assert scripted.wait(lambda: scripted.requests and scripted.requests[-1] == 0, timeout=60), proc.log_path.read_text()
    return scripted, proc


@pytest.fixture
def robot(rclpy_context, node_processes, tmp_path):
    scripted, proc = start_learner(rclpy_context, node_processes, tmp_path / 'run')
    yield scripted, proc, tmp_path / 'run'
    scripted.node.destroy_node()


def test_learner_acts_each_step_and_closes_an_episode_that_lost_tracking(robot):
    scripted, proc, run_dir = robot
    for k in range(4):
        scripted.step(0, k, scripted.observe())
        assert scripted.wait(lambda: len(scripted.commands) == k + 1, timeout=5), f'no command for step {k}'
    assert all(len(c) == 8 and all(math.isfinite(v) for v in c) for c in scripted.commands)
    # Tracking lost: the monitor's last status carries a stamp at which nothing was observed.
    scripted.time += 0.3
    scripted.step(0, 4, rclpy.time.Time(seconds=scripted.time).to_msg(), terminated=True, reason='tracking_lost')
    assert scripted.wait(lambda: scripted.requests[-1] == 1, timeout=30), proc.log_path.read_text()

    # Bad input is reported and ignored; the learner keeps going.
    broken = DiagnosticArray(status=[DiagnosticStatus(name='episode', values=[KeyValue(key='episode', value='one')])])
    scripted.status_pub.publish(broken)
    for k in range(3):
        scripted.step(1, k, scripted.observe())
    scripted.step(1, 3, scripted.observe(), truncated=True, reason='time_limit')
    proc.wait(timeout=60)
    assert proc.returncode == 0, proc.log_path.read_text()
    log = proc.log_path.read_text()
    assert "episode status KeyValue 'episode' is 'one', expected a int" in log
    records = [json.loads(line) for line in (run_dir / 'episodes.jsonl').read_text().splitlines()]
    assert [(r['episode'], r['reason'], r['steps']) for r in records] == [(0, 'tracking_lost', 4), (1, 'time_limit', 3)]
    assert records[1]['updates'] == 3      # TD3's update-to-data ratio 1 × 3 transitions (under the cap of 5)
    assert (run_dir / 'learning_curve.png').exists() and list((run_dir / 'checkpoints').glob('ckpt_*'))
    # Stand's rewards are stored scaled by RealAnt's choice for the task (1000); returns stay in m².
    assert records[0]['reward_scale'] == 1000.0 and records[1]['return'] == pytest.approx(-0.03)
    # How many of the episode's action values sat at the edge: what the buffer holds says it too.
    with np.load(sorted((run_dir / 'checkpoints').glob('ckpt_*'))[0] / 'replay_buffer.npz') as first:
        assert records[0]['saturated_action_fraction'] == pytest.approx(
            float(np.mean(np.abs(first['actions'][:4]) > 0.95)), abs=1e-4)
    newest = sorted((run_dir / 'checkpoints').glob('ckpt_*'))[-1]
    with np.load(newest / 'replay_buffer.npz') as saved:
        assert saved['rewards'][:7] == pytest.approx([-10.0] * 7)


def test_action_history_and_n_step_returns_shape_what_is_stored(rclpy_context, node_processes, tmp_path):
    scripted, proc = start_learner(rclpy_context, node_processes, tmp_path / 'run', '-p', 'action_history:=2',
                                   hyperparameters=', n_step: 2')
    for k in range(5):
        scripted.step(0, k, scripted.observe())
        assert scripted.wait(lambda: len(scripted.commands) == k + 1, timeout=5), f'no command for step {k}'
    scripted.step(0, 5, scripted.observe(), truncated=True, reason='time_limit')
    assert scripted.wait(lambda: scripted.requests[-1] == 1, timeout=30), proc.log_path.read_text()
    with np.load(sorted((tmp_path / 'run' / 'checkpoints').glob('ckpt_*'))[0] / 'replay_buffer.npz') as saved:
        obs, actions, next_obs = saved['obs'], saved['actions'], saved['next_obs']
        rewards, steps, terminated = saved['rewards'], saved['steps'], saved['terminated']
    assert obs.shape == (5, 29 * 4 + 2 * 8)
    # Transition k was acted on with actions k-1 and k-2 appended (zeros before the episode's first).
    zeros = np.zeros(8)
    for k in range(5):
        assert obs[k, -16:-8] == pytest.approx(actions[k - 1] if k >= 1 else zeros, abs=1e-6)
        assert obs[k, -8:] == pytest.approx(actions[k - 2] if k >= 2 else zeros, abs=1e-6)
    # Two-step returns (stand's rewards stored ×1000): -10 - 0.99·10, bootstrapping two steps on, where
    # action k+1 is the newest appended; the truncation leaves the last one a one-step transition.
    assert rewards == pytest.approx([-19.9] * 4 + [-10.0]) and list(steps) == [2, 2, 2, 2, 1]
    assert not terminated.any()
    for k in range(4):
        assert next_obs[k, -16:-8] == pytest.approx(actions[k + 1], abs=1e-6)
    # The actions stored are the ones commanded.
    commanded = np.array(scripted.commands[:5])
    lower, upper = robot_spec.JOINT_LOWER, robot_spec.JOINT_UPPER
    assert commanded == pytest.approx((lower + upper) / 2 + actions * (upper - lower) / 2, abs=1e-5)
    scripted.node.destroy_node()
