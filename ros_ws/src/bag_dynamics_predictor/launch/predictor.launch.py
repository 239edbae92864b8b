# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
r"""
Launch predictor_node under a namespace with the installed parameters file.

    ros2 launch bag_dynamics_predictor predictor.launch.py
    ros2 launch bag_dynamics_predictor predictor.launch.py task:=3
    ros2 launch bag_dynamics_predictor predictor.launch.py namespace:=robot1 \
        params_file:=/path/to/my.yaml bundle_path:=/path/to/bundle \
        keypoints_topic:=/camera/bag_keypoints

Topics, the service and the parameters are relative to ``namespace``
(default ``bag_dynamics``, so ``/bag_dynamics/keypoints`` and so on); the
``*_topic`` arguments remap the inputs to a robot's own topics.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "bag_dynamics_predictor"
INPUTS = ("keypoints", "spheres", "action")


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    arguments = [
        DeclareLaunchArgument("namespace", default_value="bag_dynamics", description="namespace of every name"),
        DeclareLaunchArgument(
            "params_file",
            default_value=os.path.join(share, "config", "predictor.yaml"),
            description="parameters file (keys under /**: any node name)",
        ),
        DeclareLaunchArgument("task", default_value="1", description="task whose installed bundle is loaded"),
        DeclareLaunchArgument(
            "bundle_path", default_value="", description="model bundle; empty: the task's installed one"
        ),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock for freshness"),
        *(
            DeclareLaunchArgument(f"{name}_topic", default_value=name, description=f"topic the {name} come from")
            for name in INPUTS
        ),
    ]
    node = Node(
        package=PACKAGE,
        executable="predictor_node",
        name="bag_dynamics_predictor",
        namespace=LaunchConfiguration("namespace"),
        parameters=[
            LaunchConfiguration("params_file"),
            {
                "task": ParameterValue(LaunchConfiguration("task"), value_type=int),
                "bundle_path": LaunchConfiguration("bundle_path"),
                "use_sim_time": LaunchConfiguration("use_sim_time"),
            },
        ],
        remappings=[(name, LaunchConfiguration(f"{name}_topic")) for name in INPUTS],
        output="screen",
    )
    return LaunchDescription([*arguments, node])
