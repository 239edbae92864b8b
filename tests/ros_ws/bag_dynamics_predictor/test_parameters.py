"""The parameter table: every parameter declared with a description, choices refused at start and at runtime."""

import pytest
from bag_dynamics_predictor.parameters import CHOICES, LIMIT_NAMES, check_change, declare_parameters, limits_of
from bag_dynamics_training.errors import BagDynamicsError
from rclpy.parameter import Parameter


def _node(context, overrides=None):
    import rclpy

    return rclpy.create_node("parameters_test", context=context, parameter_overrides=overrides or [])


@pytest.mark.dds
def test_every_parameter_is_declared_with_a_description(rclpy_context):
    node = _node(rclpy_context)
    try:
        declare_parameters(node)
        names = set(node._parameters)
        assert {"task", "bundle_path", "mode", "max_steps", "max_candidates", *LIMIT_NAMES, *CHOICES} <= names
        for name in names - {"use_sim_time"}:
            assert node.describe_parameter(name).description, name
        assert node.get_parameter("mode").value == "auto"
        limits = limits_of(node)
        assert limits.max_request_positions == 65536 and limits.max_action_positions == 2001
    finally:
        node.destroy_node()


@pytest.mark.dds
def test_a_value_outside_its_choices_is_refused(rclpy_context):
    node = _node(rclpy_context, [Parameter("sensor_qos", value="fast")])
    try:
        with pytest.raises(BagDynamicsError, match="parameter sensor_qos is 'fast'; allowed: sensor_data, reliable"):
            declare_parameters(node)
    finally:
        node.destroy_node()
    refused = check_change([Parameter("mode", value="best")])
    assert not refused.successful and refused.reason.startswith("mode must be one of auto, one-stage")
    assert check_change([Parameter("mode", value="one-stage"), Parameter("max_steps", value=5)]).successful
