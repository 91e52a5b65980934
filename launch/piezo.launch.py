"""Launch the piezo nanopositioner loop (trajectory, feed-forward, feedback, plant, recorder)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'piezo_control'
LOOP_NODES = ('trajectory', 'feedforward', 'feedback', 'plant')


def generate_launch_description():
    config = LaunchConfiguration('config')
    default_config = os.path.join(
        get_package_share_directory(PACKAGE), 'config', 'piezo.yaml')

    nodes = [
        Node(package=PACKAGE, executable=name, name=name,
             parameters=[config], output='screen')
        for name in LOOP_NODES
    ]
    nodes.append(Node(
        package=PACKAGE, executable='recorder', name='recorder',
        parameters=[config, {'bag_dir': LaunchConfiguration('bag')}],
        condition=IfCondition(LaunchConfiguration('use_recorder')),
        output='screen'))

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default_config,
                              description='Parameter file for all nodes'),
        DeclareLaunchArgument('use_recorder', default_value='true',
                              description='Start the recorder node'),
        DeclareLaunchArgument('bag', default_value='runs/launch/bag',
                              description='Output directory of the recorded bag'),
        *nodes,
    ])
