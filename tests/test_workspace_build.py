"""The package layout builds with colcon from a clean tree, as an ament workspace."""
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['donkey_l2d', 'graph_common', 'realant_bringup', 'rl_agents', 'sim_bridge']


def test_colcon_builds_every_package_from_a_clean_tree(tmp_path):
    workspace = tmp_path / 'ws'
    shutil.copytree(ROOT / 'src', workspace / 'src',
                    ignore=shutil.ignore_patterns('*.egg-info', '__pycache__', 'build', 'install', 'log'))
    result = subprocess.run(['colcon', 'build', '--event-handlers', 'console_direct-'], cwd=workspace,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    install = workspace / 'install'
    for package in PACKAGES:
        # The ament index marker is what `ros2 run` and get_package_prefix look for; a package.xml
        # that catkin_pkg rejects silently builds without it.
        assert (install / package / 'share/ament_index/resource_index/packages' / package).is_file(), package
        assert (install / package / 'share' / package / 'package.xml').is_file(), package
    for package, executable in [('realant_bringup', 'aruco_pose'), ('sim_bridge', 'realant_sim'),
                                ('graph_common', 'bringup'), ('graph_common', 'camera'),
                                ('realant_bringup', 'calibrate_camera'), ('realant_bringup', 'make_boards'),
                                ('graph_common', 'mcap_play'), ('graph_common', 'estop'), ('graph_common', 'topic'),
                                ('graph_common', 'diagnostics_monitor')]:
        assert (install / package / 'lib' / package / executable).is_file(), f'{package}/{executable}'


def test_every_package_xml_is_valid_for_catkin_pkg():
    from catkin_pkg.package import parse_package
    for package in PACKAGES:
        manifest = parse_package(str(ROOT / 'src' / package / 'package.xml'))
        manifest.validate()
        assert manifest.get_build_type() == 'ament_python'
        assert manifest.name == package
