"""SROS2: the shipped policy (msg_configs/sros2/policy.xml) is generated from topics.yaml, names
every topic and service, and allows every entity the nodes really create; with security on,
the planner starts in its enclave and answers only an allowed caller. That last test needs a
DDS with its security plugins and the sros2 command line (a full ROS install): elsewhere it is
skipped with the reason the rmw gives at run time."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import default_topics
from arl_planner.ros import sros2
from arl_planner.ros.transforms import TF, TF_STATIC

pytestmark = pytest.mark.ros

POLICY = config_dir() / sros2.POLICY_FILE
KINDS = {"topics": ("topic", ("publish", "subscribe")),
         "services": ("service", ("reply", "request"))}


def _allowed(path: Path = POLICY) -> dict[str, dict[str, set[str]]]:
    """enclave -> kind (publish, subscribe, reply, request) -> names, read from the file, with
    its shape checked against the SROS2 policy format (version 0.2.0)."""
    root = ET.parse(path).getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    (enclaves,) = list(root)
    assert enclaves.tag == "enclaves"
    out: dict[str, dict[str, set[str]]] = {}
    for enclave in enclaves:
        assert enclave.tag == "enclave" and enclave.get("path", "").startswith("/arl/")
        assert enclave.get("path") not in out, "one entry per enclave"
        grants = out.setdefault(enclave.get("path", ""), {
            k: set() for _, kinds in KINDS.values() for k in kinds})
        (profiles,) = list(enclave)
        (profile,) = list(profiles)
        assert profile.tag == "profile" and profile.get("ns") and profile.get("node")
        for group in profile:
            item, kinds = KINDS[group.tag]
            assert group.attrib and all(k in kinds and v == "ALLOW"
                                        for k, v in group.attrib.items()), group.attrib
            names = {e.text or "" for e in group}
            assert all(e.tag == item and (e.text or "").startswith("/") for e in group)
            for kind in group.attrib:
                grants[kind] |= names
    return out


def _enclave(node: str) -> str:
    (role,) = [r for r in sros2.ROLES if r.node == node]
    return role.enclave()


def test_the_shipped_policy_is_generated_from_topics_yaml() -> None:
    assert POLICY.read_text() == sros2.policy_xml(), \
        "stale: run python -m arl_planner.ros.sros2"
    assert sros2.main(["--check"]) == 0


def test_the_policy_names_every_topic_and_service_on_both_ends() -> None:
    allowed = _allowed()
    assert set(allowed) == {r.enclave() for r in sros2.ROLES}
    every = {kind: set().union(*(g[kind] for g in allowed.values()))
             for kind in ("publish", "subscribe", "reply", "request")}
    topics = default_topics()
    for spec in topics.topics.values():
        assert spec.name in every["publish"] and spec.name in every["subscribe"], spec.name
    for name in (TF, TF_STATIC):
        assert name in every["publish"] and name in every["subscribe"], name
    cancel = topics.services["retrain"].name.rsplit("/", 1)[0] + "/cancel_retrain"
    for name in [spec.name for spec in topics.services.values()] + [cancel]:
        assert name in every["reply"] and name in every["request"], name
    # Each service is served from one enclave only: the planner's or the bridge's.
    planner, bridge = allowed[_enclave("arl_planner")], allowed[_enclave("sim_bridge")]
    for key in ("retrain", "planner_set_parameters"):
        assert [e for e, g in allowed.items() if topics.services[key].name in g["reply"]] \
            == [_enclave("arl_planner")], key
    assert cancel in planner["reply"]
    assert topics.services["reset"].name in bridge["reply"]
    # Who may call ~/retrain, ~/cancel_retrain and ~/reset: the adapter, the Foxglove view and
    # the operator (arl retrain); the recorder only listens, the bridge never calls.
    callers = {e for e, g in allowed.items() if topics.services["retrain"].name in g["request"]}
    assert callers == {_enclave(n) for n in ("arl_adapter", "arl_foxglove",
                                             "arl_retrain_client")}
    assert {e for e, g in allowed.items() if cancel in g["request"]
            or topics.services["reset"].name in g["request"]} == {"/arl/operator"}
    recorder = allowed[_enclave("arl_recorder")]
    assert not recorder["request"] and recorder["publish"] == {"/rosout", "/parameter_events"}
    # Commands: only the planner (and a replayed bag) may send them.
    cmd = topics.cmd.name
    assert {e for e, g in allowed.items() if cmd in g["publish"]} == {
        _enclave("arl_planner"), _enclave("arl_bag_play")}


def test_a_namespaced_stack_gets_every_name_under_its_namespace(tmp_path: Path) -> None:
    out = tmp_path / "car1.xml"
    assert sros2.main(["--namespace", "car1", "--out", str(out)]) == 0
    root_names, car = _allowed(), _allowed(out)
    assert set(car) == {f"/arl/car1/{e.removeprefix('/arl/')}" for e in root_names}
    for enclave, grants in root_names.items():
        moved = car[f"/arl/car1/{enclave.removeprefix('/arl/')}"]
        for kind, names in grants.items():
            assert moved[kind] == {n if n in sros2.GLOBAL_NAMES else "/car1" + n
                                   for n in names}, (enclave, kind)
    assert {p.get("ns") for p in ET.parse(out).getroot().iter("profile")} == {"/car1"}
    with pytest.raises(SystemExit):
        sros2.main(["--namespace", "1car", "--out", str(out)])


def test_the_bridge_role_matches_the_bridges_own_list() -> None:
    from arl_sim_bridge import bridge_node

    assert set(sros2.BRIDGE_SILENT) == set(bridge_node.NOT_PUBLISHED)


# --- every entity the nodes create, from the graph ----------------------------------------------

@pytest.fixture
def nodes(tmp_path: Path, checkpoint: Path) -> Iterator[list[Any]]:
    """The bridge, planner, adapter, recorder and Foxglove view built in this process as
    ``arl stack`` starts them (their parameter files, use_sim_time included, then overrides),
    with discovery off (one participant: the graph is this process's)."""
    import rclpy

    saved = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    file = tmp_path / "params.yaml"
    file.write_text(yaml.safe_dump({name: {"ros__parameters": values} for name, values in {
        "arl_planner": {"policy": str(checkpoint), "watchdog_timeout": 60.0,
                        "publish_observation": True},
        "arl_adapter": {"policy": str(checkpoint)},
        "sim_bridge": {"scenario": "straight", "seed": 1, "cmd_timeout": 60.0},
        "arl_recorder": {"bag_dir": str(tmp_path / "bags"), "run": "sros2"},
        "arl_foxglove": {"port": 0}}.items()}))
    own = [a for name in ("arl_planner", "arl_adapter", "sim_bridge", "arl_recorder",
                          "arl_foxglove")
           for a in ("--params-file", str(config_dir() / "params" / f"{name}.yaml"))]
    rclpy.init(args=["--ros-args", *own, "--params-file", str(file)],
               domain_id=10 + (os.getpid() + zlib.crc32(b"sros2")) % 90)
    made: list[Any] = []
    try:
        from arl_planner.bag.recorder_node import Recorder
        from arl_planner.ros.adapter_node import Adapter
        from arl_planner.ros.foxglove_node import FoxgloveBridge
        from arl_planner.ros.planner_node import Planner
        from arl_sim_bridge.bridge_node import SimBridge

        for cls in (Recorder, SimBridge, Planner, Adapter, FoxgloveBridge):
            made.append(cls())
        yield made
    finally:
        for node in made:
            node.destroy_node()
        rclpy.try_shutdown()
        if saved is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved


def test_every_entity_the_nodes_create_is_allowed_in_their_enclave(nodes) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from arl_planner.contract.topics import FRAME_TOPICS

    executor = SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    planner = next(n for n in nodes if n.get_name() == "arl_planner")
    frames = {default_topics().topics[k].name for k in FRAME_TOPICS}
    deadline = time.monotonic() + 30
    while not frames <= {s.topic_name for s in planner.subscriptions}:  # once /arl/cmd is heard
        assert time.monotonic() < deadline, "the planner's frame subscriptions"
        executor.spin_once(timeout_sec=0.05)
    allowed = _allowed()
    graph = nodes[0]
    for node in nodes:
        name, ns = node.get_name(), node.get_namespace()
        grants = allowed[_enclave(name)]
        found = {
            "publish": graph.get_publisher_names_and_types_by_node(name, ns),
            "subscribe": graph.get_subscriber_names_and_types_by_node(name, ns),
            "reply": graph.get_service_names_and_types_by_node(name, ns),
            "request": graph.get_client_names_and_types_by_node(name, ns)}
        assert found["publish"] and found["reply"], name  # the graph does see the node
        for kind, entities in found.items():
            missing = sorted({topic for topic, _ in entities} - grants[kind])
            assert not missing, f"{name} may not {kind} {missing}"
    executor.shutdown()


# --- with security on (a full ROS install) ------------------------------------------------------

def _retrain(domain: int) -> str:
    result = subprocess.run([sys.executable, "-m", "arl_planner.apps.cli", "retrain",
                             "--domain-id", str(domain), "--timeout", "15"],
                            capture_output=True, text=True, timeout=120)
    return result.stdout + result.stderr


def test_the_planner_runs_in_its_enclave_and_answers_only_allowed_callers(
        children, checkpoint, ros_domain, tmp_path, monkeypatch) -> None:
    why = sros2.security_unavailable()
    if why:
        pytest.skip(f"SROS2 cannot run here: {why}")
    ros2 = shutil.which("ros2")
    if ros2 is None:
        pytest.skip("the ros2 command line (with sros2) is not installed")
    keystore = tmp_path / "keystore"
    # The instructions of docs/reliability.md, on this test's domain (the permissions name it).
    subprocess.run([ros2, "security", "create_keystore", str(keystore)], check=True,
                   capture_output=True, timeout=120)
    for role in sros2.ROLES:
        for verb, *rest in (("create_enclave",), ("create_permission", str(POLICY))):
            subprocess.run([ros2, "security", verb, str(keystore), role.enclave(), *rest],
                           check=True, capture_output=True, timeout=120)
    monkeypatch.setenv("ROS_SECURITY_KEYSTORE", str(keystore))
    monkeypatch.setenv("ROS_SECURITY_ENABLE", "true")
    monkeypatch.setenv("ROS_SECURITY_STRATEGY", "Enforce")
    monkeypatch.setenv("ROS_SECURITY_ENCLAVE_OVERRIDE", _enclave("arl_planner"))
    planner = children.start("planner", "arl_planner.ros.planner_node", policy=checkpoint)
    monkeypatch.setenv("ROS_SECURITY_ENCLAVE_OVERRIDE", "/arl/operator")
    out = _retrain(ros_domain)  # an empty buffer: refused, with the planner's reason
    assert '"success": false' in out and "too few" in out, out + children.log("planner")
    assert planner.poll() is None, children.log("planner")
    monkeypatch.setenv("ROS_SECURITY_ENCLAVE_OVERRIDE", _enclave("arl_recorder"))
    assert "too few" not in _retrain(ros_domain)  # the recorder's enclave may not call it
