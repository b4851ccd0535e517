from glob import glob

from setuptools import find_packages, setup

package_name = 'graph_common'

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
    description='Robot-agnostic pieces both robots share: camera node, image conversion, bringup runner.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'camera = graph_common.camera_node:main',
            'bringup = graph_common.bringup:main',
            'episode_logger = graph_common.episode_logger_node:main',
            'mcap_play = graph_common.mcap_play:main',
            'estop = graph_common.estop:main',
            'diagnostics_monitor = graph_common.diagnostics_monitor:main',
            'topic = graph_common.topic:main',
        ],
    },
)
