import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'mirror_pose_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={'mirror_pose_ros.body': ['data/*.npz', 'data/NOTICE']},
    include_package_data=True,
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'msg_docs'), glob('msg_docs/*.md')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='mirror_pose_ros developers',
    maintainer_email='mirror-pose-ros@users.noreply.invalid',
    description='3D human pose from a person and their mirror reflection, for ROS 2.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'mirror-pose = mirror_pose_ros.cli:main',
            'keypoint_detector = mirror_pose_ros.ros.keypoint_detector:main',
            'video_publisher = mirror_pose_ros.ros.video_publisher:main',
            'keypoint_ingestion = mirror_pose_ros.ros.keypoint_ingestion:main',
            'mirror_calibration = mirror_pose_ros.ros.mirror_calibration:main',
            'pose_fitting = mirror_pose_ros.ros.pose_fitting:main',
            'mcap_recorder = mirror_pose_ros.ros.mcap_recorder:main',
            'mcap_player = mirror_pose_ros.ros.mcap_player:main',
            'pipeline = mirror_pose_ros.ros.pipeline:main',
        ],
    },
)
