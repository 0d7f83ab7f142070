"""Node parameters: every default comes from msg_configs/params, and fits its range."""

import dataclasses
from typing import Any

import pytest

from arl_planner.bag import recorder_node
from arl_planner.contract.config import ConfigError
from arl_planner.rl.adaptive import AdaptiveConfig
from arl_planner.ros import adapter_node, params, planner_node
from arl_planner.ros.params import Param
from arl_sim_bridge import bridge_node

NODES = {module.NODE_NAME: module.PARAMS
         for module in (planner_node, adapter_node, bridge_node, recorder_node)}


class _FakeNode:
    def __init__(self, name: str) -> None:
        self.name, self.declared = name, {}

    def get_name(self) -> str:
        return self.name

    def declare_parameter(self, name: str, value: Any, descriptor: Any) -> None:
        self.declared[name] = (value, descriptor)


@pytest.mark.parametrize("name", sorted(NODES))
def test_each_node_declares_exactly_its_file_with_defaults_in_range(name: str) -> None:
    node = _FakeNode(name)
    params.declare(node, NODES[name])
    assert set(node.declared) == set(NODES[name])
    for key, (value, descriptor) in node.declared.items():
        assert descriptor.description, key
        for bounds in (*descriptor.integer_range, *descriptor.floating_point_range):
            assert bounds.from_value <= value <= bounds.to_value, (key, value)


def test_the_adapter_file_holds_the_adaptive_modules_defaults() -> None:
    values = params.defaults(adapter_node.NODE_NAME)
    for f in dataclasses.fields(AdaptiveConfig):
        assert values[f"adaptive.{f.name}"] == getattr(AdaptiveConfig(), f.name), f.name


def test_a_file_and_a_node_that_disagree_are_refused() -> None:
    extra = {**planner_node.PARAMS, "not_in_the_file": Param("x")}
    with pytest.raises(ConfigError, match=r"missing \['not_in_the_file'\]"):
        params.declare(_FakeNode(planner_node.NODE_NAME), extra)
    fewer = {k: v for k, v in planner_node.PARAMS.items() if k != "save_dir"}
    with pytest.raises(ConfigError, match=r"unknown \['save_dir'\]"):
        params.declare(_FakeNode(planner_node.NODE_NAME), fewer)
    with pytest.raises(ConfigError, match="no such file"):
        params.defaults("no_such_node")


def test_a_range_needs_both_ends_and_a_number() -> None:
    with pytest.raises(ConfigError, match="both lo and hi"):
        Param("x", lo=1).descriptor(2)
    with pytest.raises(ConfigError, match="needs a number"):
        Param("x", 0, 1).descriptor("text")
    assert Param("x", 0, 1).descriptor(0.5).floating_point_range[0].to_value == 1.0
    assert Param("x", 0, 9).descriptor(3).integer_range[0].to_value == 9


@pytest.mark.parametrize("name", [*sorted(NODES), "arl_foxglove"])
def test_each_file_applies_to_its_node_in_any_namespace(name: str) -> None:
    # rcl matches a plain "<node>" key only to the node in the root namespace: a planner in
    # /car1 would lose use_sim_time and every value of the file.
    from arl_planner.contract.config import config_dir, load_yaml

    assert list(load_yaml(config_dir() / "params" / f"{name}.yaml")) == [f"/**/{name}"]
    assert params.node_key(name) == f"/**/{name}"
