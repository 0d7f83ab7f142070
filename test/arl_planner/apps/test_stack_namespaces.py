"""arl stack's namespaces, without ROS: what each stack of --stacks N runs, and the root stack's
commands as they always were."""

from __future__ import annotations

from pathlib import Path

import pytest

from arl_planner.apps.stack import StackOptions, node_commands, process_name, split_stacks


def test_one_stack_without_a_namespace_runs_as_before() -> None:
    (stack,) = split_stacks(StackOptions(run="r"))
    assert stack == StackOptions(run="r")
    commands = node_commands(stack)
    assert [n for n, _ in commands] == ["sim_bridge", "arl_planner", "arl_adapter"]
    assert next(n for n, _ in node_commands(StackOptions(record=True))) == "arl_recorder"
    assert not any(a.startswith("__ns") for _, argv in commands for a in argv)


def test_a_namespace_goes_to_every_node() -> None:
    options = StackOptions(namespace="car1", record=True, run="r", foxglove=9000)
    (stack,) = split_stacks(options)
    assert stack.namespace == "/car1" and stack.run == "r" and stack.seed == 0
    for name, argv in node_commands(stack):
        assert name.startswith("car1/"), name
        assert argv[argv.index("__ns:=/car1") - 1] == "-r", argv


def test_n_stacks_get_their_own_namespace_seed_bag_and_port() -> None:
    options = StackOptions(stacks=3, seed=5, record=True, run="r", bag_dir=Path("b"),
                           foxglove=9000)
    stacks = split_stacks(options)
    assert [s.namespace for s in stacks] == ["/car1", "/car2", "/car3"]
    assert [s.seed for s in stacks] == [5, 6, 7]
    assert [s.bag for s in stacks] == [Path("b/r-car1"), Path("b/r-car2"), Path("b/r-car3")]
    assert [s.foxglove for s in stacks] == [9000, 9001, 9002]
    assert all(s.stacks == 1 for s in stacks)
    names = [n for s in stacks for n, _ in node_commands(s)]
    assert len(set(names)) == len(names)  # every process of every stack has its own name
    assert process_name(stacks[1], "sim_bridge") == "car2/sim_bridge"
    fleet = split_stacks(StackOptions(stacks=2, namespace="fleet/car", run="r"))
    assert [(s.namespace, s.run) for s in fleet] == [("/fleet/car1", "r-fleet.car1"),
                                                      ("/fleet/car2", "r-fleet.car2")]


@pytest.mark.parametrize("options", [StackOptions(stacks=0), StackOptions(namespace="1car"),
                                     StackOptions(namespace="car-1")])
def test_bad_stacks_are_refused(options: StackOptions) -> None:
    with pytest.raises(ValueError):
        split_stacks(options)
