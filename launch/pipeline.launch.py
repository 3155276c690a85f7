"""The live pipeline as separate nodes (needs launch_ros, i.e. a full ROS 2 install).

ros2 launch mirror_pose_ros pipeline.launch.py                 # from a keypoints topic
ros2 launch mirror_pose_ros pipeline.launch.py detector:=true  # from a camera's images
ros2 launch mirror_pose_ros pipeline.launch.py video:=gym.mp4  # a video as the camera
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory('mirror_pose_ros'), 'config',
                          'pipeline.yaml')
    video = LaunchConfiguration('video')
    with_video = PythonExpression(["'", video, "' != ''"])
    with_detector = PythonExpression(["'", LaunchConfiguration('detector'), "' == 'true' or '",
                                      video, "' != ''"])
    nodes = [Node(package='mirror_pose_ros', executable=name, name=name, parameters=[params],
                  output='screen')
             for name in ('keypoint_ingestion', 'mirror_calibration', 'pose_fitting',
                          'mcap_recorder')]
    nodes.append(Node(package='mirror_pose_ros', executable='keypoint_detector',
                      name='keypoint_detector', parameters=[params], output='screen',
                      condition=IfCondition(with_detector)))
    nodes.append(Node(package='mirror_pose_ros', executable='video_publisher',
                      name='video_publisher', output='screen', condition=IfCondition(with_video),
                      parameters=[params, {'source': video, 'compressed': True}]))
    return LaunchDescription([
        DeclareLaunchArgument('detector', default_value='false',
                              description='run keypoint_detector on the image topic'),
        DeclareLaunchArgument('video', default_value='',
                              description='play this video as the camera (JPEG)'),
        *nodes,
    ])
