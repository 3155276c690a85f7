"""The live pipeline as separate nodes (needs launch_ros, i.e. a full ROS 2 install)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory('mirror_pose_ros'), 'config',
                          'pipeline.yaml')
    return LaunchDescription([
        Node(package='mirror_pose_ros', executable=name, name=name, parameters=[params],
             output='screen')
        for name in ('keypoint_ingestion', 'mirror_calibration', 'pose_fitting',
                     'mcap_recorder')
    ])
