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
``*_topic`` arguments remap the inputs to a robot's own topics. The
parameters file wins over the node's defaults; ``task``, ``bundle_path`` and
``use_sim_time`` override it only when they are passed. The node is a
lifecycle node that configures and activates itself (``autostart``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from bag_dynamics_predictor.launch_arguments import OVERRIDES, parameter_overrides
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode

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
        # Empty: not given, the parameters file's value (or the node's default) stands.
        DeclareLaunchArgument("task", default_value="", description="task whose installed bundle is loaded"),
        DeclareLaunchArgument("bundle_path", default_value="", description="model bundle folder"),
        DeclareLaunchArgument("use_sim_time", default_value="", description="true: use /clock for freshness"),
        *(
            DeclareLaunchArgument(f"{name}_topic", default_value=name, description=f"topic the {name} come from")
            for name in INPUTS
        ),
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=_node)])


def _node(context: LaunchContext) -> list[LifecycleNode]:
    given = {name: LaunchConfiguration(name).perform(context) for name in OVERRIDES}
    return [
        LifecycleNode(
            package=PACKAGE,
            executable="predictor_node",
            name="bag_dynamics_predictor",
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file"), parameter_overrides(given)],
            remappings=[(name, LaunchConfiguration(f"{name}_topic")) for name in INPUTS],
            output="screen",
        )
    ]
