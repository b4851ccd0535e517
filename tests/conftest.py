"""Shared test fixtures: a private ROS domain per test, node processes, rclpy contexts.

Every test that touches DDS gets its own ROS_DOMAIN_ID (held with a file
lock, so concurrent pytest sessions on one machine never share one) and
discovery limited to localhost. Node processes are started exactly as a
user starts them (`ros2run <pkg> <exe> --ros-args ...`) and are always
stopped, even when the test fails.
"""
import fcntl
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LOCK_DIR = Path('/tmp/rlrobot_ros_domains')
# Linux: domain ids 0-101 map to ports outside the ephemeral range.
DOMAIN_IDS = range(1, 102)


def _acquire_domain():
    LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_IDS)
    for offset in range(len(DOMAIN_IDS)):
        domain_id = DOMAIN_IDS[(start + offset) % len(DOMAIN_IDS)]
        handle = open(LOCK_DIR / f'{domain_id}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain_id, handle
        except BlockingIOError:
            handle.close()
    raise RuntimeError('no free ROS_DOMAIN_ID')


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS_DOMAIN_ID nobody else on this machine uses during the test."""
    domain_id, handle = _acquire_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        yield domain_id
    finally:
        handle.close()


@pytest.fixture
def rclpy_context(ros_domain):
    """An initialised rclpy Context on the test's domain; nodes made with it are destroyed after."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        # Shutting a context down does not destroy its nodes, and a node left alive (a test that
        # failed before its cleanup) would keep its DDS entities, latched data included, in this
        # process, where a later test that gets the same domain would see them.
        import gc
        from rclpy.node import Node
        for node in [obj for obj in gc.get_objects() if issubclass(type(obj), Node)]:   # type(): no properties run
            if node.context is context:
                try:
                    node.destroy_node()
                except Exception:   # already destroyed
                    pass
        context.try_shutdown()


class NodeProcesses:
    """Starts node executables as separate processes and always stops them."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.processes = []

    def start(self, package, executable, *ros_args, params_file=None, namespace=None, name=None, args=()):
        cmd = ['ros2run', package, executable, *args, '--ros-args']
        if namespace:
            cmd += ['-r', f'__ns:={namespace}']
        if name:
            cmd += ['-r', f'__node:={name}']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        cmd += list(ros_args)
        log = open(self.log_dir / f'{name or executable}.log', 'w')
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        proc.log_path = Path(log.name)
        self.processes.append(proc)
        return proc

    def stop_all(self, timeout=10.0):
        for proc in self.processes:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + timeout
        for proc in self.processes:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


@pytest.fixture
def node_processes(ros_domain, tmp_path):
    nodes = NodeProcesses(tmp_path)
    try:
        yield nodes
    finally:
        nodes.stop_all()


@pytest.fixture
def servo_probe(rclpy_context):
    """The other end of servo_driver's topics (tests/servo_probe.py), closed after the test."""
    from servo_probe import Probe
    probe = Probe(rclpy_context)
    yield probe
    probe.close()


def spin_until(executor, predicate, timeout):
    """Spin `executor` until predicate() is true or `timeout` seconds pass; returns predicate()."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        executor.spin_once(timeout_sec=0.05)
    return predicate()
