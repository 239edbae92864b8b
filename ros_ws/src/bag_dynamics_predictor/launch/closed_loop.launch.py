# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
r"""
Launch a closed loop without a robot: bag_world, predictor_node and the planner.

    ros2 launch bag_dynamics_predictor closed_loop.launch.py goal_path:=/path/to/goal.npy
    ros2 launch bag_dynamics_predictor closed_loop.launch.py goal_path:=goal.npy task:=1 seed:=3 \
        candidates:=32 horizon:=30 replan_every:=10

All three share ``namespace`` (default ``bag_dynamics``): the world publishes
the clouds the predictor and the planner subscribe to and executes the
actions the planner publishes; the predictor and the planner run on the
world's simulated clock (``use_sim_time``), and all three on one ``task``: a
pushing task's pushes or an opening task's openings (7, 8, 17, 18) are
planned. ``goal_path``: a ``.npy`` file of the goal keypoint shape (K, 3) in
the world frame.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "bag_dynamics_predictor"


def generate_launch_description() -> LaunchDescription:
    def argument(name: str, default: str, description: str) -> DeclareLaunchArgument:
        return DeclareLaunchArgument(name, default_value=default, description=description)

    def value(name: str, kind: type) -> ParameterValue:
        return ParameterValue(LaunchConfiguration(name), value_type=kind)

    arguments = [
        argument("namespace", "bag_dynamics", "namespace of every name"),
        argument("task", "1", "task of the world, the installed bundle and the planner (pushing or opening)"),
        argument("seed", "0", "the world's start scene"),
        argument("goal_path", "", "a .npy file of the goal keypoint shape (K, 3)"),
        argument("candidates", "16", "candidate actions per decision"),
        argument("horizon", "30", "steps each candidate is predicted"),
        argument("replan_every", "10", "frames between decisions"),
    ]
    namespace = LaunchConfiguration("namespace")
    world = Node(package=PACKAGE, executable="bag_world", namespace=namespace, output="screen",
                 parameters=[{"task": value("task", int), "seed": value("seed", int)}])  # fmt: skip
    predictor = Node(package=PACKAGE, executable="predictor_node", name="bag_dynamics_predictor",
                     namespace=namespace, output="screen",
                     parameters=[{"task": value("task", int), "use_sim_time": True}])  # fmt: skip
    planner = Node(package=PACKAGE, executable="planner_node", namespace=namespace, output="screen",
                   parameters=[{"goal_path": LaunchConfiguration("goal_path"), "task": value("task", int),
                                "candidates": value("candidates", int), "horizon": value("horizon", int),
                                "replan_every": value("replan_every", int), "use_sim_time": True}])  # fmt: skip
    return LaunchDescription([*arguments, world, predictor, planner])
