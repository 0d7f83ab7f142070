"""Scenario files: the paper's five load, bad ones are refused with a clear message."""

import pytest

from arl_planner.contract.config import ConfigError
from arl_sim_bridge.scenario import load_scenario


def test_paper_scenarios():
    s1, s2, s3, s4, s5 = (load_scenario(f"s{i}") for i in range(1, 6))
    assert (s1.map.n_blocks, s1.traffic.density, s1.map.lanes, s1.spawn_lane) == \
        (6, 0.1, "random", "random")
    assert s2.traffic.density == 0.4
    assert (s3.map.lanes, s3.spawn_lane) == (3, "random")
    assert (s4.map.lanes, s4.spawn_lane) == (3, "middle")
    assert (s5.map.n_blocks, s5.traffic.density) == (7, 0.7)


def test_a_user_scenario_file(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("name: mine\nmap: {n_blocks: 2, lanes: 2}\nspawn_lane: 1\n")
    config = load_scenario(path)
    assert (config.name, config.map.n_blocks, config.spawn_lane) == ("mine", 2, 1)
    assert config.reward.success == 10.0  # defaults from sim.yaml


@pytest.mark.parametrize(("text", "message"), [
    ("trafic: {density: 0.1}", r"unknown field\(s\) \['trafic'\]"),
    ("traffic: {density: 1.5}", r"traffic.density: got 1.5, expected <= 1.0"),
    ("traffic: {density: fast}", r"traffic.density: got 'fast', expected a number"),
    ("spawn_lane: left", r"spawn_lane: got 'left', expected one of \['random', 'middle'\]"),
    ("map: {lanes: many}", r"map.lanes: got 'many'"),
    ("map: {block_types: [Curve, Loop]}", r"block_types\[1\]: got 'Loop', expected one of"),
    ("map: {n_blocks: 2.5}", r"map.n_blocks: got 2.5, expected an integer"),
    ("reward: {lateral: 1}", r"reward.lateral: got 1, expected true or false"),
    ("episode: {max_steps: .nan}", r"episode.max_steps: got nan"),
    ("- just a list", r"expected a mapping at the top level"),
    ("map: [1, 2", r"not valid YAML"),
])
def test_bad_scenario_files_are_refused(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_scenario(path)


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match=r"unknown scenario 's9'; known: \["):
        load_scenario("s9")


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")


def test_each_robustness_variant_is_s1_with_one_thing_changed():
    from dataclasses import asdict

    from arl_planner.contract.config import config_dir

    s1 = asdict(load_scenario("s1"))
    files = sorted((config_dir() / "scenarios" / "robustness").glob("*.yaml"))
    assert len(files) == 10
    for path in files:
        variant = asdict(load_scenario(f"robustness/{path.stem}"))
        changed = {(part, key) for part in ("map", "traffic") for key in s1[part]
                   if variant[part][key] != s1[part][key]}
        assert len(changed) == 1, (path.stem, changed)
        assert {k for k in s1 if k not in ("map", "traffic", "name", "description")
                and variant[k] != s1[k]} == set(), path.stem
