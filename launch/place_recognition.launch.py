"""Both nodes, parameters from config/place_recognition.yaml.

    ros2 launch place_recognition place_recognition.launch.py image:=/camera/image_raw
    ros2 launch place_recognition place_recognition.launch.py params_file:=/path/to/my.yaml
    ros2 launch place_recognition place_recognition.launch.py dds_profile:=true   # large best-effort frames

`dds_profile:=true` sets FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2, Jazzy) and FASTDDS_DEFAULT_PROFILES_FILE
(Fast DDS 3) to config/fastdds_large_frames.xml for every process this launch starts (a camera driver
started elsewhere needs them too; see docs/ros2.md, "Image QoS").
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def generate_launch_description():
    share = get_package_share_directory('place_recognition')
    params = os.path.join(share, 'config', 'place_recognition.yaml')
    profile = os.path.join(share, 'config', 'fastdds_large_frames.xml')
    params_file = LaunchConfiguration('params_file')
    image = LaunchConfiguration('image')
    use_profile = IfCondition(LaunchConfiguration('dds_profile'))
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=params, description='YAML with both nodes\' parameters'),
        DeclareLaunchArgument('image', default_value='image', description='camera topic (Image, or its /compressed)'),
        DeclareLaunchArgument('dds_profile', default_value='false',
                              description='true: Fast DDS profile with a 16 MB shared-memory segment, for large '
                                          'best-effort frames (config/fastdds_large_frames.xml)'),
        *[SetEnvironmentVariable(name, profile, condition=use_profile) for name in PROFILE_VARIABLES],
        Node(package='place_recognition', executable='sift_node', name='sift_node', output='screen',
             parameters=[params_file]),
        Node(package='place_recognition', executable='place_node', name='place_node', output='screen',
             parameters=[params_file],
             remappings=[('image', image), ('image/compressed', [image, '/compressed'])]),
    ])
