"""What a caller on the domain can set: every node's parameters as rclpy holds them, set through
``Node.set_parameters`` (what the parameter service a remote ``ros2 param set`` reaches does),
in this process with discovery off. Read-only parameters (``save_dir``, ``save_after_retrain``,
``buffer_capacity``, ...) are refused after start, every range is enforced on a set, and a
start-up value outside a range (``buffer_capacity`` 3e6) stops the node before it allocates."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from arl_planner.bag import recorder_node
from arl_planner.ros import adapter_node, foxglove_node, params, planner_node
from arl_sim_bridge import bridge_node

pytestmark = pytest.mark.ros

MODULES = (planner_node, adapter_node, bridge_node, recorder_node, foxglove_node)


@pytest.fixture
def env(in_process: Callable[..., Any]) -> Any:
    return in_process()


def _node(module: Any, env: Any, **overrides: Any) -> Node:
    node = env.add(Node(module.NODE_NAME, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    params.declare(node, module.PARAMS)
    return node


def _other_value(value: Any) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if isinstance(value, str):
        return value + "-changed"
    return list(value)[:-1] if value else ["x"]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.NODE_NAME)
def test_read_only_parameters_are_refused_after_start(module: Any,
                                                      env: Any) -> None:
    node = _node(module, env)
    read_only = [k for k, p in module.PARAMS.items() if p.read_only]
    assert read_only, module.NODE_NAME
    for key in read_only:
        before = node.get_parameter(key).value
        result = node.set_parameters([Parameter(key, value=_other_value(before))])[0]
        assert not result.successful and "read-only" in result.reason, (key, result.reason)
        after = node.get_parameter(key).value
        assert after == before or (math.isnan(after) and math.isnan(before)), key


def test_the_planners_file_writing_parameters_are_read_only(env: Any) -> None:
    node = _node(planner_node, env)
    for key, value in (("save_dir", "/etc/arl"), ("save_after_retrain", True)):
        result = node.set_parameters([Parameter(key, value=value)])[0]
        assert not result.successful, key
    assert node.get_parameter("save_after_retrain").value is False


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.NODE_NAME)
def test_every_range_is_enforced_on_a_set(module: Any, env: Any) -> None:
    node = _node(module, env)
    checked = []
    for key, param in module.PARAMS.items():
        if param.hi is None or param.read_only:
            continue
        checked.append(key)
        kind = type(node.get_parameter(key).value)
        for bad in (kind(param.hi) * 2 + 1, kind(param.lo) - 1):
            result = node.set_parameters([Parameter(key, value=bad)])[0]
            assert not result.successful, (key, bad)
        good = node.set_parameters([Parameter(key, value=kind(param.hi))])[0]
        assert good.successful, (key, good.reason)
    if module is planner_node:
        assert {"retrain.updates", "retrain.min_interval", "watchdog_timeout"} <= set(checked)


def test_an_oversized_buffer_is_refused_at_start(env: Any) -> None:
    with pytest.raises(InvalidParameterValueException, match="buffer_capacity"):
        _node(planner_node, env, buffer_capacity=3_000_000)
    node = _node(planner_node, env, buffer_capacity=2_000_000)  # the bound itself is fine
    assert node.get_parameter("buffer_capacity").value == 2_000_000


def test_a_planner_refuses_a_steering_alpha_outside_its_range_at_start(env: Any) -> None:
    with pytest.raises(InvalidParameterValueException, match="steering_alpha"):
        _node(planner_node, env, steering_alpha=0.0)


def test_retrain_min_interval_set_at_run_time_takes_effect(env: Any) -> None:
    import time

    from std_srvs.srv import Trigger

    node = env.node("arl_planner.ros.planner_node", "Planner")
    node.core._retrain_at = time.monotonic() - 1.0  # as if a session was accepted 1 s ago

    def answer() -> str:
        return node._on_retrain(Trigger.Request(), Trigger.Response()).message

    assert "too soon" not in answer()  # the file's 0.05 s: refused for too few transitions
    assert node.set_parameters([Parameter("retrain.min_interval", value=3600.0)])[0].successful
    assert "calls must be at least 3600.0 s apart" in answer()
