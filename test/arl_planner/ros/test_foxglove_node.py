"""The Foxglove node's pure parts: where it may bind, the schemas, the parameters (its /tf
and /tf_static: test_transforms.py)."""

from __future__ import annotations

import pytest
from rcl_interfaces.msg import ParameterType, ParameterValue

from arl_planner.apps.stack import StackOptions, node_commands
from arl_planner.ros import foxglove_node
from arl_planner.ros.params import defaults


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_binds_without_a_flag(host: str) -> None:
    assert foxglove_node.check_host(host, allow_remote=False) == host


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::", "example.org"])
def test_anything_else_needs_allow_remote(host: str) -> None:
    with pytest.raises(ValueError, match="allow_remote"):
        foxglove_node.check_host(host, allow_remote=False)
    assert foxglove_node.check_host(host, allow_remote=True) == host


def test_the_stack_passes_the_flag_only_for_another_host() -> None:
    def params(**kw: object) -> list[str]:
        (argv,) = [a for n, a in node_commands(StackOptions(**kw)) if n == "arl_foxglove"]
        return argv

    assert "arl_foxglove" not in [n for n, _ in node_commands(StackOptions())]
    local = params(foxglove=9001)
    assert "port:=9001" in local and "allow_remote:=false" in local
    assert "allow_remote:=true" in params(foxglove=9001, foxglove_host="0.0.0.0")


def test_the_parameter_file_matches_the_node() -> None:
    computed = {k for k, p in foxglove_node.PARAMS.items() if p.computed is not None}
    assert set(defaults(foxglove_node.NODE_NAME)) == set(foxglove_node.PARAMS) - computed
    assert defaults(foxglove_node.NODE_NAME)["host"] == "127.0.0.1"


def test_schemas_are_ros2msg_text_with_their_dependencies() -> None:
    text = foxglove_node.ros2msg_schema("nav_msgs/msg/Odometry").decode()
    assert text.startswith("std_msgs/Header header\n") and "MSG: geometry_msgs/Pose" in text
    assert b"TransformStamped[] transforms" in foxglove_node.ros2msg_schema(
        foxglove_node.TF_TYPE)
    with pytest.raises(ValueError, match="not a ROS 2 Jazzy message type"):
        foxglove_node.ros2msg_schema("nope/msg/Nope")


def test_parameters_keep_their_types() -> None:
    def value(kind: int, **kw: object) -> ParameterValue:
        return ParameterValue(type=kind, **kw)

    p = foxglove_node._parameter("/arl_planner.x", value(ParameterType.PARAMETER_DOUBLE,
                                                          double_value=1.0))
    assert p.type is not None and p.get_value() == 1.0
    p = foxglove_node._parameter("/arl_planner.n", value(ParameterType.PARAMETER_INTEGER,
                                                          integer_value=7))
    assert p.get_value() == 7
    p = foxglove_node._parameter("/arl_planner.l", value(ParameterType.PARAMETER_STRING_ARRAY,
                                                          string_array_value=["a", "b"]))
    assert p.get_value() == ["a", "b"]
