"""reward_monitor: RealAnt's episode authority.

It turns the estimated torso `pose` and `twist` (never simulator ground
truth) into one step record per control period on `episode_status`, and runs
the episode life cycle:

    reset --(learner ready)--> running --(time limit, left the arena)--> truncated --> reset
                                   \\----(flipped, tracking lost)---------> terminated --> reset

A termination's last reward is charged the task's worst step reward for each
step the episode did not run (realant_bringup.tasks), so that ending early
never pays.

`episode_status` (diagnostic_msgs/DiagnosticArray, reliable; the format is
in graph_common.episode_status): one message per step, stamped with the
step's observation. Step 0 of an episode has reward 0: a reward belongs to
the step it arrives at, as the result of the action before it.

The learner says when it is ready for an episode on `learner/next_episode`
(std_msgs/Int64, transient local: the index it wants next, -1 while busy
training). During a reset the monitor itself commands the servos to the
neutral pose (the robot has no free reset) for `reset_duration_s`, then to
the task's start pose for `start_pose_duration_s` (`start_pose_deg`; stand
starts crouched, see tasks.TASK_START_POSES_DEG, walk and turn from the
neutral pose; on the real robot this is where a standup pose goes); with
`reset_service` set (the simulator's, standing in for a human), a robot that
flipped, left the arena or was lost to the camera is also put back (before
every episode with `put_back_every_episode`, so each starts at the same
place). If poses stop arriving mid-episode, the episode
ends ('tracking_lost') and the servos are commanded to the neutral pose
instead of acting on stale data. A pose or twist with a NaN or infinite
value is rejected with a logged error, as if it had not arrived (so input
that stays broken ends the episode the same way: tracking lost).
"""
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from std_msgs.msg import Float64MultiArray, Int64
from std_srvs.srv import Trigger

from graph_common.diagnostics import OK, WARN, diagnostic_array, diagnostic_status
from graph_common.episode_status import EpisodeStep
from graph_common.parameters import described
from graph_common.spinning import run_node
from graph_common.stamped_buffer import StampedBuffer, stamp_to_ns
from graph_common.throttled_log import ThrottledLog
from realant_bringup import robot_spec, tasks
from realant_bringup.joint_commands import joint_command_message


class RewardMonitor(Node):
    def __init__(self):
        super().__init__('reward_monitor')
        defaults = tasks.TaskSettings()
        self.declare_parameter('task', defaults.task, described('stand | turn | walk'))
        self.declare_parameter('max_steps', 200, described('steps per episode (time limit: truncation)'))
        self.declare_parameter('control_rate_hz', robot_spec.CONTROL_RATE_HZ, described('steps per second'))
        self.declare_parameter('stand_height', defaults.stand_height, described('stand: target torso height, m'))
        self.declare_parameter('turn_target_yaw', defaults.turn_target_yaw, described('turn: target yaw, rad'))
        self.declare_parameter('walk_direction', defaults.walk_direction, described('walk: direction, rad'))
        self.declare_parameter('max_tilt_deg', math.degrees(defaults.max_tilt), described('flipped beyond this'))
        self.declare_parameter('arena_min', list(defaults.arena_min), described('x, y lower bounds, m'))
        self.declare_parameter('arena_max', list(defaults.arena_max), described('x, y upper bounds, m'))
        self.declare_parameter('walk_speed_bound', defaults.walk_speed_bound,
                               described("walk: m/s; the worst step reward is minus this"))
        self.declare_parameter('termination_penalty', defaults.termination_penalty,
                               described('charge a termination the worst reward of each step not run'))
        self.declare_parameter('pose_timeout_s', 0.5, described('no step (no usable pose and twist with a new stamp) this long mid-episode: tracking lost'))
        self.declare_parameter('reset_duration_s', 1.0, described('servos held at neutral between episodes'))
        self.declare_parameter('start_pose_deg', [0.0], described(
            "pose an episode starts from, after the neutral one (8 angles, deg, JOINT_NAMES order; "
            "[0.0] = the task's own: stand crouched, walk and turn none)"))
        self.declare_parameter('start_pose_duration_s', 1.0, described('how long the start pose is held'))
        self.declare_parameter('reset_service', '', described("service putting the robot back ('' = none)"))
        self.declare_parameter('put_back_every_episode', False, described(
            'call reset_service before every episode, not only after a flip, leaving the arena or lost tracking'))
        self.declare_parameter('wait_for_learner', True, described('start episodes only when the learner asks'))
        self.declare_parameter('algorithm', '', described('recorded in episode_status for the logs'))
        self.declare_parameter('seed', 0, described('recorded in episode_status for the logs'))
        self.declare_parameter('diagnostics_period_s', 1.0, described('how often /diagnostics is published (wall time)'))
        get = lambda name: self.get_parameter(name).value  # noqa: E731

        self.settings = tasks.TaskSettings(
            task=get('task'), stand_height=get('stand_height'), turn_target_yaw=get('turn_target_yaw'),
            walk_direction=get('walk_direction'), max_tilt=math.radians(get('max_tilt_deg')),
            arena_min=tuple(get('arena_min')), arena_max=tuple(get('arena_max')),
            walk_speed_bound=get('walk_speed_bound'), termination_penalty=get('termination_penalty'))
        if self.settings.task not in tasks.TASKS:
            raise ValueError(f"parameter 'task': unknown task '{self.settings.task}' (choose one of "
                             f"{', '.join(tasks.TASKS)})")
        self.max_steps = get('max_steps')
        self.period_ns = int(1e9 / get('control_rate_hz'))
        self.pose_timeout_ns = int(get('pose_timeout_s') * 1e9)
        self.wait_for_learner = get('wait_for_learner')
        start_pose = list(get('start_pose_deg'))
        if len(start_pose) == 1:
            start_pose = tasks.TASK_START_POSES_DEG.get(self.settings.task)
        # The reset sequence: (pose, seconds) commanded in turn before the next episode may start.
        self.reset_sequence = [(robot_spec.NEUTRAL_POSE, get('reset_duration_s'))]
        if start_pose is not None:
            self.reset_sequence.append((robot_spec.validate_joint_vector(np.radians(start_pose), 'start_pose_deg'),
                                        get('start_pose_duration_s')))
        self.labels = {'task': self.settings.task, 'algorithm': get('algorithm'), 'seed': str(get('seed'))}

        reliable = QoSProfile(depth=50)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.log = ThrottledLog(self.get_logger())
        self.poses = StampedBuffer()
        self.status_pub = self.create_publisher(DiagnosticArray, 'episode_status', reliable)
        self.command_pub = self.create_publisher(Float64MultiArray, 'joint_commands', reliable)
        self.create_subscription(PoseStamped, 'pose', self._on_pose, reliable)
        self.create_subscription(TwistStamped, 'twist', self._on_twist, reliable)
        self.create_subscription(Int64, 'learner/next_episode', self._on_learner, latched)
        self.reset_client = self.create_client(Trigger, get('reset_service')) if get('reset_service') else None
        self.put_back_every_episode = get('put_back_every_episode')
        self.create_timer(1.0 / get('control_rate_hz'), self._tick)
        # On the wall clock: in lockstep, simulated time crawls while the learner trains.
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', reliable)
        self.create_timer(get('diagnostics_period_s'), self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.rejected = {'poses': 0, 'twists': 0}
        self.waiting_twist = None       # the newest twist whose pose had not arrived yet
        self.rejected_reported = dict(self.rejected)
        self.episode_ends = {}          # reason -> count

        self.phase = 'reset'
        self.episode = 0
        self.requested_episode = -1 if self.wait_for_learner else 0
        self.step = 0
        self.episode_return = 0.0
        self.last_step_ns = None        # stamp of the last step's observation
        self.last_input_clock_ns = None  # node clock at the last step (or the episode's start)
        self.reset_started_ns = None    # node clock when the reset phase began
        self.needs_put_back = False

    # --- inputs ---
    def _on_learner(self, msg: Int64):
        self.requested_episode = msg.data

    def _on_pose(self, msg: PoseStamped):
        p, o = msg.pose.position, msg.pose.orientation
        if not np.all(np.isfinite([p.x, p.y, p.z, o.x, o.y, o.z, o.w])):
            self.log.error('ignoring a pose with non-finite values')
            self.rejected['poses'] += 1
            return
        if abs(math.sqrt(o.x ** 2 + o.y ** 2 + o.z ** 2 + o.w ** 2) - 1.0) > 0.1:
            self.log.error('ignoring a pose whose orientation is not a unit quaternion')
            self.rejected['poses'] += 1
            return
        self.poses.add(msg)
        # Its twist (same stamp) may have come first: the step happens now.
        if self.waiting_twist is not None and self.waiting_twist.header.stamp == msg.header.stamp:
            twist, self.waiting_twist = self.waiting_twist, None
            self._on_twist(twist)

    def _on_twist(self, twist: TwistStamped):
        """A step happens when a twist arrives: its pose (same stamp) came just before it."""
        if self.phase != 'running':
            return
        stamp = stamp_to_ns(twist.header.stamp)
        pose = self.poses.exact(stamp)
        if pose is None:
            self.waiting_twist = twist    # (topics are delivered independently: its pose may be on its way)
            return
        v, w = twist.twist.linear, twist.twist.angular
        if not np.all(np.isfinite([v.x, v.y, v.z, w.x, w.y, w.z])):
            self.log.error('ignoring a twist with non-finite values: no step at its stamp')
            self.rejected['twists'] += 1
            return
        if self.last_step_ns is not None and stamp - self.last_step_ns < 0.9 * self.period_ns:
            return   # the camera runs faster than the control rate (or the stamp is old): no step
        # The lost-tracking clock restarts at each step, not at each input: inputs with old or
        # repeated stamps make no steps and must not keep an episode alive.
        self.last_input_clock_ns = self.get_clock().now().nanoseconds
        p, o, v = pose.pose.position, pose.pose.orientation, twist.twist.linear
        position, quaternion = np.array([p.x, p.y, p.z]), (o.x, o.y, o.z, o.w)
        reward = 0.0 if self.last_step_ns is None else tasks.reward(self.settings, position, quaternion,
                                                                    (v.x, v.y, v.z))
        if self.last_step_ns is not None:
            self.step += 1
        self.last_step_ns = stamp
        reason = tasks.end_reason(self.settings, position, quaternion)
        if reason:
            self._end_episode(twist.header.stamp, reward, terminated=reason in tasks.TERMINAL_REASONS,
                              reason=reason)
            return
        if self.step >= self.max_steps:
            self._end_episode(twist.header.stamp, reward, terminated=False, reason='time_limit')
            return
        self.episode_return += reward
        self._publish_status(twist.header.stamp, reward)

    # --- life cycle ---
    def _tick(self):
        now = self.get_clock().now().nanoseconds
        if self.phase == 'running':
            if self.last_input_clock_ns is not None and now - self.last_input_clock_ns > self.pose_timeout_ns:
                self.get_logger().warn('no step (no usable pose and twist) for too long: ending the episode (tracking lost) '
                                       'and commanding the neutral pose')
                self._end_episode(self.get_clock().now().to_msg(), 0.0, terminated=True, reason='tracking_lost')
            return
        # reset phase: each pose of the reset sequence in turn (neutral, then the start pose),
        # then start when the learner asks. (Commands stop after that: the servos hold, and a
        # lockstep simulator idles while the learner trains.)
        if self.reset_started_ns is None:
            self.reset_started_ns = now
            if self.needs_put_back and self.reset_client is not None:
                if not self.reset_client.service_is_ready():
                    self.get_logger().warn(f'reset service {self.reset_client.srv_name} is not available: '
                                           'the robot is not put back')
                self.reset_client.call_async(Trigger.Request())
            self.needs_put_back = False
        elapsed_s, pose = (now - self.reset_started_ns) / 1e9, None
        for sequence_pose, seconds in self.reset_sequence:
            if elapsed_s < seconds:
                pose = sequence_pose
                break
            elapsed_s -= seconds
        if pose is not None:
            self.command_pub.publish(joint_command_message(pose))
        elif self.requested_episode >= 0:
            self._start_episode(self.requested_episode)

    def _start_episode(self, index):
        self.episode, self.phase = index, 'running'
        self.step, self.episode_return, self.last_step_ns = 0, 0.0, None
        self.last_input_clock_ns = self.get_clock().now().nanoseconds
        self.reset_started_ns = None
        if self.wait_for_learner:
            self.requested_episode = -1    # the learner asks again for the one after
        self.get_logger().info(f'episode {index} starts ({self.settings.task})')

    def _end_episode(self, stamp, reward, terminated, reason):
        if terminated:
            reward += tasks.termination_reward(self.settings, self.max_steps - self.step)
        self.episode_return += reward
        self._publish_status(stamp, reward, terminated=terminated, truncated=not terminated, reason=reason)
        self.get_logger().info(f'episode {self.episode} {reason}: {self.step} steps, return {self.episode_return:.3f}')
        self.phase = 'reset'
        self.episode_ends[reason] = self.episode_ends.get(reason, 0) + 1
        self.needs_put_back = self.put_back_every_episode or reason in ('flipped', 'left_arena', 'tracking_lost')
        self.command_pub.publish(joint_command_message(robot_spec.NEUTRAL_POSE))
        if not self.wait_for_learner:
            self.requested_episode = self.episode + 1

    def _publish_diagnostics(self):
        rejected_now = {kind: n - self.rejected_reported[kind] for kind, n in self.rejected.items()}
        self.rejected_reported = dict(self.rejected)
        if self.phase == 'running':
            message = f'episode {self.episode} running, step {self.step} of {self.max_steps}'
        else:
            message = (f'between episodes, episode {self.requested_episode} requested' if self.requested_episode >= 0
                       else 'between episodes, waiting for the learner')
        level = OK
        if any(rejected_now.values()):
            level = WARN
            message += '; non-finite input rejected: ' + ', '.join(f'{n} {kind}' for kind, n in rejected_now.items() if n)
        now = self.get_clock().now().nanoseconds
        values = {'task': self.settings.task, 'phase': self.phase, 'episode': self.episode, 'step': self.step,
                  'return so far': f'{self.episode_return:.6g}',
                  'seconds since the last step': 'n/a' if self.last_input_clock_ns is None
                  else f'{(now - self.last_input_clock_ns) / 1e9:.3f}',
                  'rejected poses': self.rejected['poses'], 'rejected twists': self.rejected['twists'],
                  **{f'episodes ended {reason}': n for reason, n in sorted(self.episode_ends.items())}}
        self.diagnostics_pub.publish(diagnostic_array(
            self.get_clock().now().to_msg(),
            diagnostic_status(f'{self.get_name()}: episodes', level, message, values)))

    def _publish_status(self, stamp, reward, terminated=False, truncated=False, reason=''):
        step = EpisodeStep(self.episode, self.step, reward, self.episode_return, terminated, truncated, reason,
                           self.labels)
        self.status_pub.publish(step.to_message(stamp, hardware_id=self.get_namespace()))


def main(args=None):
    return run_node(RewardMonitor, args)


if __name__ == '__main__':
    main()
