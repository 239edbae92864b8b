# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
The predictor node's parameter table: names, defaults, ranges and descriptions.

:func:`declare_parameters` declares every one on a node and refuses values
outside their choices; :func:`check_change` is the set-parameters callback's
check; :func:`limits_of` reads the request bounds into a :class:`Limits`.
"""

from __future__ import annotations

from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.model.predictor import MODES
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from bag_dynamics_predictor.limits import Limits

DEFAULT_TASK = 1
QOS_CHOICES = ("sensor_data", "reliable")
AUTO = "auto"  # the mode parameter's default: the bundle's served mode (chosen on its validation split)
MODE_CHOICES = (AUTO, *MODES)
DEVICES = ("cpu", "cuda")
LIMIT_NAMES = ("workspace_limit", "max_radius", "max_spheres", "min_time_step", "max_time_step",
               "max_action_positions", "max_request_positions")  # fmt: skip
CHOICES = {"mode": MODE_CHOICES, "sensor_qos": QOS_CHOICES, "device": DEVICES}


def _integers(low: int, high: int) -> dict[str, list[IntegerRange]]:
    return {"integer_range": [IntegerRange(from_value=low, to_value=high, step=1)]}


def _floats(low: float, high: float) -> dict[str, list[FloatingPointRange]]:
    return {"floating_point_range": [FloatingPointRange(from_value=low, to_value=high)]}


def declare_parameters(node: Node) -> None:
    """Declare every parameter of the predictor node; raise on a value outside its choices."""

    def declare(name: str, value: object, description: str, **limits: object) -> None:
        node.declare_parameter(name, value, ParameterDescriptor(description=description, **limits))

    declare("task", DEFAULT_TASK, "task 1..20 whose installed bundle is loaded (when bundle_path is empty)",
            read_only=True, **_integers(1, 20))  # fmt: skip
    declare("bundle_path", "", "model bundle folder; empty: the installed bundle of parameter task", read_only=True)
    declare("mode", AUTO, f"default rollout mode: {', '.join(MODE_CHOICES)} (auto: the bundle's choice on "
            "its validation split)")  # fmt: skip
    declare("max_steps", 120, "largest rollout (steps) a request or action may ask for", **_integers(1, 1000))
    declare("max_candidates", 256, "most candidate actions a predict_rollouts request may carry",
            **_integers(1, 4096))  # fmt: skip
    declare("max_input_age", 1.0, "seconds (node clock) a received cloud stays usable for an action",
            **_floats(0.0, 3600.0))  # fmt: skip
    declare("stamp_tolerance", 0.5, "seconds an action's stamp may differ from its clouds' (stamp 0: now)",
            **_floats(0.0, 3600.0))  # fmt: skip
    declare("frame_id", "", "z-up frame the clouds and actions must be in; empty: the bundle's (its training data's); "
            "outputs in the input frame")  # fmt: skip
    declare("use_tf2", False, "move inputs in other frames into frame_id (or the bundle's) with tf2 at their stamps "
            "(needs tf2_ros); false: refuse them", read_only=True)  # fmt: skip
    declare("sensor_qos", "sensor_data", f"QoS of the cloud subscriptions: {', '.join(QOS_CHOICES)}",
            read_only=True)  # fmt: skip
    # One thread: torch's pool stalls when another process holds a core (a 10-step rollout took 18 s
    # with 2 threads and 0.2-0.6 s with 1 on a busy 2-core machine); 0 leaves torch's default.
    declare("torch_threads", 1, "torch intra-op threads per worker; 0: torch's default (all cores)",
            read_only=True, **_integers(0, 256))  # fmt: skip
    declare("workers", 2, "service requests predicted in parallel (beside one topic rollout)", read_only=True,
            **_integers(1, 64))  # fmt: skip
    declare("device", "cpu", "torch device: cpu or cuda", read_only=True)
    declare("autostart", True, "configure and activate at start; false: wait for a lifecycle manager",
            read_only=True)  # fmt: skip
    declare("service_markers", False, "also publish rollout_markers for service rollouts")
    defaults = Limits()
    declare("workspace_limit", defaults.workspace_limit, "largest |coordinate| (m) of any position",
            read_only=True, **_floats(1e-6, 1e6))  # fmt: skip
    declare("max_radius", defaults.max_radius, "largest sphere or action radius (m)", read_only=True,
            **_floats(1e-6, 1e3))  # fmt: skip
    declare("max_spheres", defaults.max_spheres, "most free spheres in a scene", read_only=True,
            **_integers(0, 4096))  # fmt: skip
    declare("max_action_positions", defaults.max_action_positions, "most positions one action may carry",
            read_only=True, **_integers(2, 1_000_000))  # fmt: skip
    declare("max_request_positions", defaults.max_request_positions,
            "most action positions of one request in all (candidates x positions)", read_only=True,
            **_integers(2, 100_000_000))  # fmt: skip
    declare("min_time_step", defaults.min_time_step, "smallest action time_step (s)", read_only=True,
            **_floats(1e-6, 3600.0))  # fmt: skip
    declare("max_time_step", defaults.max_time_step, "largest action time_step (s)", read_only=True,
            **_floats(1e-6, 3600.0))  # fmt: skip
    for name, allowed in CHOICES.items():
        value = node.get_parameter(name).value
        if value not in allowed:
            raise BagDynamicsError(f"parameter {name} is {value!r}; allowed: {', '.join(allowed)}")


def check_change(parameters: list[Parameter]) -> SetParametersResult:
    """Refuse a runtime change to a value outside a parameter's choices (ranges rclpy checks itself)."""
    for p in parameters:
        allowed = CHOICES.get(p.name)
        if allowed is not None and p.value not in allowed:
            return SetParametersResult(successful=False, reason=f"{p.name} must be one of {', '.join(allowed)}")
    return SetParametersResult(successful=True)


def limits_of(node: Node) -> Limits:
    """Read the request bounds from the node's parameters."""
    return Limits(**{name: node.get_parameter(name).value for name in LIMIT_NAMES})
