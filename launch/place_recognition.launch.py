"""Both nodes, parameters from config/place_recognition.yaml.

    ros2 launch place_recognition place_recognition.launch.py image:=/camera/image_raw
    ros2 launch place_recognition place_recognition.launch.py params_file:=/path/to/my.yaml
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory('place_recognition'), 'config', 'place_recognition.yaml')
    params_file = LaunchConfiguration('params_file')
    image = LaunchConfiguration('image')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=params, description='YAML with both nodes\' parameters'),
        DeclareLaunchArgument('image', default_value='image', description='camera topic (Image, or its /compressed)'),
        Node(package='place_recognition', executable='sift_node', name='sift_node', output='screen',
             parameters=[params_file]),
        Node(package='place_recognition', executable='place_node', name='place_node', output='screen',
             parameters=[params_file],
             remappings=[('image', image), ('image/compressed', [image, '/compressed'])]),
    ])
