"""topics.yaml is loaded with the config mechanism: entries and QoS are config dataclasses."""

import copy

import pytest

from arl_planner.contract.config import ConfigError, config_dir, load_yaml
from arl_planner.contract.topics import (
    QosSpec,
    RecordedNames,
    TopicSpec,
    check_namespace,
    default_topics,
    namespaced,
    parse_topics,
    recorded_namespace,
    relative_to,
)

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


# --- namespaces ----------------------------------------------------------------------------

@pytest.mark.parametrize(("given", "expected"), [
    ("", ""), ("/", ""), ("car1", "/car1"), ("/car1", "/car1"), ("/car1/", "/car1"),
    ("fleet/car_2", "/fleet/car_2"), (" car1 ", "/car1")])
def test_namespaces_are_made_absolute(given: str, expected: str) -> None:
    assert check_namespace(given) == expected


@pytest.mark.parametrize("bad", ["1car", "car-1", "a//b", "car 1", "~car", "car.1"])
def test_a_namespace_that_ros_refuses_is_refused_here(bad: str) -> None:
    with pytest.raises(ValueError, match="not a ROS namespace"):
        check_namespace(bad)


def test_without_a_namespace_every_name_is_topics_yamls() -> None:
    topics = default_topics()
    names = [s.name for s in (*topics.topics.values(), *topics.services.values())]
    for ns in ("", "/"):  # what a CLI default and Node.get_namespace() give
        assert [namespaced(n, ns) for n in names] == names


def test_a_namespace_prefixes_every_name_and_comes_off_again() -> None:
    assert namespaced("/arl/cmd", "car1") == "/car1/arl/cmd"
    assert namespaced("/clock", "/fleet/car1") == "/fleet/car1/clock"
    assert namespaced("/arl_planner/retrain", "car1") == "/car1/arl_planner/retrain"
    assert relative_to("/car1/arl/cmd", "/car1") == "/arl/cmd"
    assert relative_to("/car10/arl/cmd", "/car1") == "/car10/arl/cmd"  # another namespace
    assert relative_to("/arl/cmd", "") == "/arl/cmd"
    with pytest.raises(ValueError, match="not absolute"):
        namespaced("arl/cmd", "car1")


def test_the_namespace_of_a_recording_is_found_from_its_topic_names() -> None:
    root = [s.name for s in default_topics().topics.values()] + ["/tf", "/tf_static"]
    assert recorded_namespace(root) == ""
    assert recorded_namespace([namespaced(n, "car2") for n in root]) == "/car2"
    assert recorded_namespace(["/fleet/car1/arl/ego/odom", "/fleet/car1/tf"]) == "/fleet/car1"
    assert recorded_namespace(["/rosout", "/other"]) == ""
    assert recorded_namespace(["/car1/arl/ego/odom", "/arl/ego/odom"]) == ""  # the plain ones


def test_recorded_names_come_back_to_the_contracts() -> None:
    listed = RecordedNames(["/car1/arl/ego/odom", "/car1/tf", "/rosout"])
    assert listed.namespace == "/car1"
    assert listed.contract("/car1/arl/ego/odom") == "/arl/ego/odom"
    assert listed.contract("/car2/arl/ego/odom") == "/car2/arl/ego/odom"  # not this car's
    assert listed.recorded("/arl/cmd") == "/car1/arl/cmd"
    unlisted = RecordedNames()  # a bag cut short: from the first stack topic met
    assert unlisted.contract("/rosout") == "/rosout" and unlisted.namespace is None
    assert unlisted.contract("/car2/tf_static") == "/tf_static"
    assert unlisted.namespace == "/car2" and unlisted.contract("/car2/clock") == "/clock"
    root = RecordedNames(["/arl/ego/odom"])
    assert root.namespace == "" and root.contract("/arl/ego/odom") == "/arl/ego/odom"
