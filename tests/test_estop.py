"""estop, the operator's stop for the embedded default: from the keyboard or once, to the real servo driver.

The driver runs as a process against the RealAnt firmware's pseudo-terminal fake, so what is checked is
what reaches the board: `detach_servos` when the stop goes on, `attach_servos` when it is released.
"""
import subprocess
import time

import pytest

from fakes.realant_firmware_fake import RealAntFirmwareFake
from servo_probe import Probe, start_driver


def run_estop(*args, timeout=30):
    return subprocess.run(['ros2run', 'graph_common', 'estop', *args], capture_output=True, text=True,
                          timeout=timeout)


def test_estop_once_fails_when_nothing_listens(ros_domain):
    result = run_estop('--on', '--wait', '1')
    assert result.returncode == 1
    assert 'nothing subscribes to /estop after 1 s' in result.stderr


@pytest.fixture
def probe(rclpy_context):
    probe = Probe(rclpy_context)
    yield probe
    probe.close()


def test_estop_reaches_the_servo_driver_once_and_from_the_keyboard(tmp_path, node_processes, probe):
    with RealAntFirmwareFake(tmp_path / 'ttyACM_realant') as fake:
        start_driver(node_processes, 'firmware', fake.port)
        probe.wait_for_driver()
        assert fake.wait_for(lambda: b'attach_servos\n' in fake.received_lines, 3.0)

        def count(line):
            return fake.received_lines.count(line)

        # Once: on, then off. Each call returns only when the driver has acknowledged the message.
        result = run_estop('--on')
        assert result.returncode == 0, result.stderr
        assert '/estop: ON (stopped); 1 node(s) listening' in result.stdout
        assert fake.wait_for(lambda: count(b'detach_servos\n') == 1, 3.0)
        result = run_estop('--off')
        assert result.returncode == 0, result.stderr
        assert fake.wait_for(lambda: count(b'attach_servos\n') == 2, 3.0)

        # At the keyboard (here a pipe): nothing is sent until a key asks; space stops, r releases.
        tool = subprocess.Popen(['ros2run', 'graph_common', 'estop'], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            time.sleep(2.0)
            assert count(b'detach_servos\n') == 1
            tool.stdin.write(' ')
            tool.stdin.flush()
            assert fake.wait_for(lambda: count(b'detach_servos\n') == 2, 10.0)
            tool.stdin.write('r')
            tool.stdin.flush()
            assert fake.wait_for(lambda: count(b'attach_servos\n') == 3, 10.0)
            tool.stdin.write('q')
            tool.stdin.flush()
            output, _ = tool.communicate(timeout=10)
        finally:
            if tool.poll() is None:
                tool.kill()
        assert tool.returncode == 0, output
        assert '/estop: not set by this tool' in output and '/estop: ON (stopped)' in output
        assert '/estop: released' in output
