"""pose_tracking_monitor: live error of the camera-based pose against ground truth.

A simulator-only tool (it reads `/sim/<robot>/ground_truth_pose`, which the
learning path never does). It pairs each estimated `pose` with the ground
truth of the same stamp and shows, as a progress display, how many frames
got a pose and the position and yaw errors; on shutdown it prints a summary.
"""
import collections
import math

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from tqdm import tqdm

from graph_common import transforms as tf
from graph_common.parameters import described
from graph_common.stamped_buffer import stamp_to_ns
from graph_common.spinning import run_node


def yaw_of(pose) -> float:
    o = pose.orientation
    return tf.quaternion_to_euler((o.x, o.y, o.z, o.w))[2]


def position_of(pose) -> np.ndarray:
    return np.array([pose.position.x, pose.position.y, pose.position.z])


class PoseTrackingMonitor(Node):
    def __init__(self):
        super().__init__('pose_tracking_monitor')
        self.declare_parameter('report_period_s', 1.0, described('how often the display is refreshed (wall s)'))
        self.declare_parameter('window', 200, described('frames in the rolling error statistics'))
        namespace = self.get_namespace() if self.get_namespace() != '/' else '/realant'
        reliable = QoSProfile(depth=50)
        self.truth = collections.OrderedDict()     # stamp -> ground-truth pose, waiting for its estimate
        self.frames = 0          # ground-truth frames (one per camera frame) since the first estimate arrived
        self.matched = 0
        self.last_matched = -1   # stamp of the last matched estimate (-1: none yet)
        window = self.get_parameter('window').value
        self.position_errors = collections.deque(maxlen=window)
        self.yaw_errors = collections.deque(maxlen=window)
        self.all_position_errors, self.all_yaw_errors = [], []
        self.create_subscription(PoseStamped, f'/sim{namespace}/ground_truth_pose', self._on_truth, reliable)
        self.create_subscription(PoseStamped, 'pose', self._on_estimate, reliable)
        self.progress = tqdm(desc='pose tracking', unit=' frames', dynamic_ncols=True, mininterval=0.5)
        self.create_timer(self.get_parameter('report_period_s').value, self._refresh)

    def _on_truth(self, msg: PoseStamped):
        self.truth[stamp_to_ns(msg.header.stamp)] = msg.pose
        while len(self.truth) > 400:               # estimates never come for frames without a pose
            self.truth.popitem(last=False)

    def _on_estimate(self, msg: PoseStamped):
        key = stamp_to_ns(msg.header.stamp)
        truth = self.truth.get(key)
        if truth is None:
            return
        # Frames are counted from the first estimate on: before it, the
        # estimator may simply not have been running yet.
        if self.last_matched < 0:
            self.frames += 1
        else:
            self.frames += sum(1 for stamp in self.truth if self.last_matched < stamp <= key)
        self.last_matched = key
        self.matched += 1
        error = float(np.linalg.norm(position_of(msg.pose) - position_of(truth)))
        yaw_error = abs(math.degrees(tf.wrap_angle(yaw_of(msg.pose) - yaw_of(truth))))
        for store, value in ((self.position_errors, error), (self.all_position_errors, error),
                             (self.yaw_errors, yaw_error), (self.all_yaw_errors, yaw_error)):
            store.append(value)

    def _refresh(self):
        self.progress.n = self.frames
        if self.position_errors:
            self.progress.set_postfix_str(
                f'pose on {100.0 * self.matched / max(1, self.frames):.0f}% | '
                f'error {1e3 * np.median(self.position_errors):.1f} mm (p95 '
                f'{1e3 * np.percentile(self.position_errors, 95):.1f}) | '
                f'yaw {np.median(self.yaw_errors):.2f}°', refresh=False)
        self.progress.refresh()

    def summary(self) -> str:
        if not self.all_position_errors:
            return f'pose tracking: {self.frames} frames, no pose matched ground truth'
        errors, yaws = np.array(self.all_position_errors), np.array(self.all_yaw_errors)
        return (f'pose tracking summary: {self.matched}/{self.frames} frames with a pose; position error median '
                f'{1e3 * np.median(errors):.1f} mm, p95 {1e3 * np.percentile(errors, 95):.1f} mm; yaw error median '
                f'{np.median(yaws):.2f}°, p95 {np.percentile(yaws, 95):.2f}°')


def print_summary(node):
    node.progress.close()
    print(node.summary(), flush=True)


def main(args=None):
    return run_node(PoseTrackingMonitor, args, on_exit=print_summary)


if __name__ == '__main__':
    main()
