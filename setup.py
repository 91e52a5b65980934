from glob import glob

from setuptools import find_packages, setup

package_name = 'piezo_control'

# Kept as a module-level literal so tests can read it with ast.
CONSOLE_SCRIPTS = [
    'trajectory = piezo_control.ros.nodes.trajectory_node:main',
    'feedforward = piezo_control.ros.nodes.feedforward_node:main',
    'feedback = piezo_control.ros.nodes.feedback_node:main',
    'plant = piezo_control.ros.nodes.plant_node:main',
    'recorder = piezo_control.ros.nodes.recorder_node:main',
    'piezo-launch = piezo_control.ros.launcher:main',
    'piezo-sim = piezo_control.tools.sim_cli:main',
    'piezo-bench = piezo_control.ros.bench:main',
    'piezo-identify = piezo_control.tools.identification.cli:main',
    'piezo-analyze = piezo_control.tools.analysis.cli:main',
    'piezo-replay = piezo_control.ros.replay:main',
    'piezo-diagnose = piezo_control.tools.diagnose.cli:main',
    'piezo-recover = piezo_control.tools.recover:main',
    'piezo-synthesize = piezo_control.tools.synthesis:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.npz')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Piezo Control Team',
    maintainer_email='piezo-control@example.org',
    description='ROS 2 control of a piezo nanopositioner, with a simulated plant.',
    license='Apache-2.0',
    python_requires='>=3.10',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
