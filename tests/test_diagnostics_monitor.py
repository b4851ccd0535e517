"""diagnostics_monitor: the latest status of each name, from a real node's /diagnostics over DDS."""
import subprocess

import pytest

from fakes.realant_firmware_fake import RealAntFirmwareFake
from graph_common.diagnostics import WARN, diagnostic_array, diagnostic_status
from graph_common.diagnostics_monitor import StatusBoard
from servo_probe import Probe, start_driver


def test_the_board_keeps_the_latest_status_per_name_and_marks_silent_ones_stale():
    from builtin_interfaces.msg import Time
    board = StatusBoard(name_filter='servo')
    board.on_array(diagnostic_array(Time(), diagnostic_status('servo_driver: bus', WARN, 'estop: torque off',
                                                              {'estop': 'true'}),
                                    diagnostic_status('camera: camera', WARN, 'no frames', {})), now=10.0)
    board.on_array(diagnostic_array(Time(), diagnostic_status('servo_driver: hip_1', WARN, 'hot', {'t': 61})),
                   now=12.0)
    table = board.table(stale_s=5.0, verbose=True, now=16.0).splitlines()
    assert table[0].startswith('STALE (was WARN)') and 'servo_driver: bus' in table[0] and '(6.0 s ago)' in table[0]
    assert table[1].strip() == 'estop: true'
    assert table[2].startswith('WARN ') and 'servo_driver: hip_1' in table[2] and 'hot' in table[2]
    assert not any('camera' in line for line in table)


@pytest.mark.timeout(120)
def test_monitor_shows_what_the_servo_driver_reports(tmp_path, node_processes, rclpy_context):
    probe = Probe(rclpy_context)
    with RealAntFirmwareFake(tmp_path / 'ttyACM_realant') as fake:
        start_driver(node_processes, 'firmware', fake.port)
        probe.wait_for_driver(timeout=30.0)
        probe.close()
        result = subprocess.run(['ros2run', 'graph_common', 'diagnostics_monitor', '--once', '6',
                                 '--filter', 'servo_driver'], capture_output=True, text=True, timeout=60)
        unmatched = subprocess.run(['ros2run', 'graph_common', 'diagnostics_monitor', '--once', '4',
                                    '--filter', 'no such node'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    bus = [line for line in lines if 'servo_driver: servo bus (firmware on' in line]
    assert bus and bus[0].split()[0] in ('OK', 'WARN'), result.stdout   # WARN: a slow feedback window
    assert any('servo_driver: hip_1 (servo id 1)' in line for line in lines), result.stdout
    assert any(line.strip().startswith('temperature') for line in lines), result.stdout
    assert unmatched.returncode == 1 and "none named '*no such node*'" in unmatched.stderr, unmatched.stderr


def test_monitor_once_fails_when_nothing_reports(ros_domain):
    result = subprocess.run(['ros2run', 'graph_common', 'diagnostics_monitor', '--once', '1'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and 'no /diagnostics in 1 s' in result.stderr
