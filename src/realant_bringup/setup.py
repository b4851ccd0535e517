from glob import glob

from setuptools import find_packages, setup

package_name = 'realant_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Real-world RL maintainers',
    maintainer_email='maintainers@realworld-rl.org',
    description='RealAnt hardware nodes, camera perception (ArUco pose), calibration and parameter files.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'aruco_pose = realant_bringup.aruco_pose_node:main',
            'calibrate_camera = realant_bringup.calibrate_camera:main',
            'make_boards = realant_bringup.make_boards:main',
            'scripted_gait = realant_bringup.scripted_gait_node:main',
            'reward_monitor = realant_bringup.reward_monitor_node:main',
            'servo_driver = realant_bringup.servo_driver_node:main',
        ],
    },
)
