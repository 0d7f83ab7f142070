"""topics.yaml is loaded with the config mechanism: entries and QoS are config dataclasses."""

import copy

import pytest

from arl_planner.contract.config import ConfigError, config_dir, load_yaml
from arl_planner.contract.topics import QosSpec, TopicSpec, default_topics, parse_topics

RAW = load_yaml(config_dir() / "topics.yaml")


def test_the_shipped_file_loads():
    topics = default_topics()
    assert topics.odom == TopicSpec("odom", "/arl/ego/odom", "nav_msgs/msg/Odometry",
                                    QosSpec("reliable", "volatile", "keep_last", 10))
    assert topics.services["retrain"].key == "retrain"
    assert parse_topics(RAW, "t.yaml") == topics


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["topics"]["odom"].update(name="odom"),
     r"^t.yaml: topics.odom.name: got 'odom', expected a string matching '/"),
    (lambda d: d["topics"]["odom"].update(type="nav_msgs/Odometry"),
     r"^t.yaml: topics.odom.type: got 'nav_msgs/Odometry', expected .*<package>/msg/<Name>"),
    (lambda d: d["services"]["retrain"].update(type="std_srvs/msg/Trigger"),
     r"^t.yaml: services.retrain.type: got 'std_srvs/msg/Trigger', expected"),
    (lambda d: d["topics"]["odom"]["qos"].update(depth=0),
     r"^t.yaml: topics.odom.qos.depth: got 0, expected >= 1$"),
    (lambda d: d["topics"]["odom"]["qos"].update(history="all"),
     r"^t.yaml: topics.odom.qos.history: got 'all', expected one of \['keep_last', 'keep_all'\]"),
    (lambda d: d["topics"]["odom"].pop("qos"),
     r"^t.yaml: topics.odom: missing field\(s\) \['qos'\]"),
    (lambda d: d["topics"]["odom"].update(rate=10),
     r"^t.yaml: topics.odom: unknown field\(s\) \['rate'\]"),
    (lambda d: d["topics"].pop("odom"), r"^t.yaml: topics \['odom'\] are missing$"),
    (lambda d: d.pop("services"), r"^t.yaml: missing field\(s\) \['services'\]$"),
])
def test_bad_entries_are_refused_by_name(edit, message):
    data = copy.deepcopy(RAW)
    edit(data)
    with pytest.raises(ConfigError, match=message):
        parse_topics(data, "t.yaml")


def test_a_spec_built_in_code_is_validated_too():
    with pytest.raises(ConfigError, match=r"QosSpec.reliability: got 'sure', expected one of"):
        QosSpec("sure", "volatile", "keep_last", 1)
    assert QosSpec.from_policy_names("BEST_EFFORT", "SYSTEM_DEFAULT", "KEEP_ALL", 0) == QosSpec(
        "best_effort", "volatile", "keep_all", 1)
