from glob import glob

from setuptools import find_packages, setup

package_name = 'rl_agents'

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
    description='Robot-agnostic RL algorithms (REDQ, TD3, SAC), replay buffer and the learner node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'learner = rl_agents.learner_node:main',
        ],
    },
)
