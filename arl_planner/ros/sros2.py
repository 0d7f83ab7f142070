"""SROS2 access control for the stack: one enclave per node, with the topics and services it
may use, generated from ``msg_configs/topics.yaml`` (the one source of the names) into the
SROS2 policy file ``msg_configs/sros2/policy.xml`` (format version 0.2.0).

    python -m arl_planner.ros.sros2           # rewrite the shipped policy
    python -m arl_planner.ros.sros2 --check   # exit 1 if it is out of date
    python -m arl_planner.ros.sros2 --probe   # can this install run SROS2? (exit 1: no, why)
    python -m arl_planner.ros.sros2 --namespace car1 --out car1.xml   # a namespaced stack's

The policy only takes effect with a DDS built with its security plugins (a full ROS install).
The Fast DDS 2.14 of the PyPI wheels has none: :func:`security_unavailable` asks the rmw at run
time and returns its refusal. ``docs/reliability.md`` ("The network") has the commands that
turn the policy into a keystore. No rclpy here: the probe runs it in a child process.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import FRAME_TOPICS, Topics, check_namespace, default_topics
from arl_planner.ros.transforms import TF, TF_STATIC

POLICY_FILE = Path("sros2") / "policy.xml"
"""Under ``msg_configs/``."""
POLICY_VERSION = "0.2.0"
ENCLAVE_ROOT = "/arl"
"""Every enclave of the stack is ``/arl/<node>`` (``--ros-args --enclave /arl/<node>``), or
``/arl/<namespace>/<node>`` for a stack in a namespace."""
EVERY_TOPIC = "*every topic*"
"""In a :class:`Role`: every topic of topics.yaml, and ``/tf`` and ``/tf_static``."""

NODE_PUBLISHES = ("/rosout",)
NODE_PUBLISHES_AND_SUBSCRIBES = ("/parameter_events",)
NODE_REPLIES = ("~/describe_parameters", "~/get_parameter_types", "~/get_parameters",
                "~/list_parameters", "~/set_parameters", "~/set_parameters_atomically",
                "~/get_type_description")
"""What every rclpy node of Jazzy creates: its log, parameter events and parameter services,
and the type description service."""
LIFECYCLE_REPLIES = ("~/change_state", "~/get_available_states", "~/get_available_transitions",
                     "~/get_state", "~/get_transition_graph")
LIFECYCLE_PUBLISHES = ("~/transition_event",)
BRIDGE_SILENT = ("cmd", "planner_status", "adapter_decisions", "planner_observation")
"""The topics of topics.yaml the bridge does not publish (its ``NOT_PUBLISHED``)."""
CANCEL_RETRAIN = "~/cancel_retrain"
"""The planner's session cancel, beside ``~/retrain`` (not in topics.yaml)."""

SECURITY_MISSING = "doesn't have the security libraries"
"""What rmw_fastrtps says when its Fast DDS was built without security (-DSECURITY=OFF)."""
_PROBE = """\
import rclpy
try:
    rclpy.init()
    rclpy.create_node("arl_security_probe")
    print("PROBE-STARTED")
except Exception as exc:
    print("PROBE-FAILED " + " ".join(str(exc).split()))
"""


@dataclass(frozen=True)
class Role:
    """What one node may do. Names are keys of topics.yaml (topics or services), absolute
    names, ``~/name`` (the node's own) or ``@node/name`` (another node's, in the same
    namespace); :data:`EVERY_TOPIC` stands for all topics, less ``except_topics``."""

    node: str
    doc: str
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    reply: tuple[str, ...] = ()
    request: tuple[str, ...] = ()
    sim_time: bool = False
    lifecycle: bool = False
    except_topics: tuple[str, ...] = ()
    enclave_name: str = ""
    """The enclave's last part (default: the node name)."""

    def enclave(self, namespace: str = "") -> str:
        """``/arl/<name>``, or ``/arl/<namespace>/<name>`` for a stack in a namespace."""
        return f"{ENCLAVE_ROOT}{check_namespace(namespace)}/{self.enclave_name or self.node}"


PLANNER = "arl_planner"
ROLES = (
    Role("sim_bridge", "the simulator bridge (arl_sim_bridge/bridge_node.py)",
         publish=(EVERY_TOPIC,), except_topics=BRIDGE_SILENT, subscribe=("cmd",),
         reply=("reset",)),
    Role(PLANNER, "the planner, a lifecycle node (arl_planner/ros/planner_node.py)",
         publish=("cmd", "planner_status", "planner_observation"),
         subscribe=(*FRAME_TOPICS, "episode_step"),
         reply=("retrain", CANCEL_RETRAIN, "planner_set_parameters"),
         sim_time=True, lifecycle=True),
    Role("arl_adapter", "the adaptive module (arl_planner/ros/adapter_node.py)",
         publish=("adapter_decisions",), subscribe=("episode_outcome", "crash", "planner_status"),
         request=("planner_set_parameters", "retrain"), sim_time=True),
    Role("arl_recorder", "the MCAP recorder (arl_planner/bag/recorder_node.py)",
         subscribe=(EVERY_TOPIC,)),
    Role("arl_foxglove", "the live Foxglove view (arl_planner/ros/foxglove_node.py)",
         subscribe=(EVERY_TOPIC,),
         request=("retrain", f"@{PLANNER}/get_parameters", f"@{PLANNER}/list_parameters")),
    Role("arl_stack", "arl stack's own node: outcomes and step reports (apps/stack.py)",
         subscribe=("episode_outcome", "episode_step")),
    Role("arl_retrain_client", "the operator (arl retrain's node): calls ~/retrain, "
         "~/cancel_retrain, the planner's parameters and the bridge's ~/reset",
         subscribe=("planner_status", "bridge_status"),
         request=("planner_set_parameters", "retrain", f"@{PLANNER}/cancel_retrain", "reset"),
         enclave_name="operator"),
    Role("arl_bag_play", "arl bag play: republishes a recording (bag/bag_play.py)",
         publish=(EVERY_TOPIC,)),
)
"""Each node of the stack and what it may do."""


GLOBAL_NAMES = (*NODE_PUBLISHES, *NODE_PUBLISHES_AND_SUBSCRIBES)
"""Names that stay where they are in a namespaced stack (rcl's log and parameter events)."""


def _resolve(name: str, prefix: str, node: str) -> str:
    """The absolute name of a stack name (``/...``, ``~/...``, ``@node/...``) in a stack whose
    names lie under ``prefix`` (``""``: topics.yaml's names as they are)."""
    if name.startswith("~/"):
        return f"{prefix}/{node}/{name[2:]}"
    if name.startswith("@"):
        return f"{prefix}/{name[1:]}"
    if not name.startswith("/"):
        raise ValueError(f"name {name!r}: expected a topics.yaml key, '/...', '~/...' or "
                         "'@node/...'")
    return name if name in GLOBAL_NAMES else prefix + name


def _topics(names: Iterable[str], topics: Topics, role: Role, prefix: str) -> list[str]:
    out: set[str] = set()
    for name in names:
        if name == EVERY_TOPIC:
            out |= {prefix + spec.name for key, spec in topics.topics.items()
                    if key not in role.except_topics}
            out |= {prefix + TF, prefix + TF_STATIC}
        elif name in topics.topics:
            out.add(prefix + topics.topics[name].name)
        else:
            out.add(_resolve(name, prefix, role.node))
    return sorted(out)


def _services(names: Iterable[str], topics: Topics, role: Role, prefix: str) -> list[str]:
    return sorted({prefix + topics.services[n].name if n in topics.services
                   else _resolve(n, prefix, role.node) for n in names})


def grants(role: Role, topics: Topics | None = None, namespace: str = ""
           ) -> dict[str, list[str]]:
    """The absolute names ``role`` may ``publish``, ``subscribe``, ``reply`` (serve) and
    ``request`` (call), its node's own entities included, in a stack in ``namespace`` (every
    stack name under it, as ``--ros-args -r __ns:=`` puts them; ``/rosout`` and
    ``/parameter_events`` stay global)."""
    topics = topics or default_topics()
    ns = check_namespace(namespace)
    publish = [*role.publish, *NODE_PUBLISHES, *NODE_PUBLISHES_AND_SUBSCRIBES,
               *(LIFECYCLE_PUBLISHES if role.lifecycle else ())]
    subscribe = [*role.subscribe, *NODE_PUBLISHES_AND_SUBSCRIBES,
                 *(("clock",) if role.sim_time else ())]
    reply = [*role.reply, *NODE_REPLIES, *(LIFECYCLE_REPLIES if role.lifecycle else ())]
    return {"publish": _topics(publish, topics, role, ns),
            "subscribe": _topics(subscribe, topics, role, ns),
            "reply": _services(reply, topics, role, ns),
            "request": _services(role.request, topics, role, ns)}


def policy_xml(topics: Topics | None = None, namespace: str = "") -> str:
    """The SROS2 policy of every role, as the text of ``msg_configs/sros2/policy.xml`` (the
    root namespace) or of a policy for a stack in ``namespace``."""
    topics = topics or default_topics()
    ns = check_namespace(namespace) or "/"
    root = ET.Element("policy", version=POLICY_VERSION)
    enclaves = ET.SubElement(root, "enclaves")
    for role in ROLES:
        enclaves.append(ET.Comment(f" {role.doc} "))
        enclave = ET.SubElement(enclaves, "enclave", path=role.enclave(namespace))
        profile = ET.SubElement(ET.SubElement(enclave, "profiles"), "profile", ns=ns,
                                node=role.node)
        for kind, names in grants(role, topics, namespace).items():
            if not names:
                continue
            tag, item = ("topics", "topic") if kind in ("publish", "subscribe") else (
                "services", "service")
            group = ET.SubElement(profile, tag, {kind: "ALLOW"})
            for name in names:
                ET.SubElement(group, item).text = name
    ET.indent(root, space="  ")
    where = f" for namespace {ns}" if ns != "/" else ""  # (an XML comment has no "--")
    header = ('<?xml version="1.0" encoding="UTF-8"?>\n'
              f"<!-- Generated{where} by `python -m arl_planner.ros.sros2` from\n"
              "     msg_configs/topics.yaml and ROLES in arl_planner/ros/sros2.py: do not edit."
              " -->\n")
    return header + ET.tostring(root, encoding="unicode") + "\n"


def security_unavailable(timeout: float = 60.0) -> str | None:
    """Why this install cannot run SROS2, or None where it can.

    A child process starts a node with ``ROS_SECURITY_ENABLE=true``, ``Enforce`` and an empty
    enclave: a DDS with security refuses it for the missing keys; one without says so (the
    wheels' rmw_fastrtps: "This Fast DDS version doesn't have the security libraries"); one that
    starts it does not enforce security at all.
    """
    with tempfile.TemporaryDirectory() as keystore:
        (Path(keystore) / "enclaves" / "probe").mkdir(parents=True)
        env = dict(os.environ, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
                   ROS_SECURITY_KEYSTORE=keystore, ROS_SECURITY_ENCLAVE_OVERRIDE="/probe",
                   ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
        try:
            result = subprocess.run([sys.executable, "-c", _PROBE], env=env, text=True,
                                    capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"the security probe did not finish within {timeout} s"
    said = [line for line in result.stdout.splitlines() if line.startswith("PROBE-")]
    if not said:
        return f"the security probe could not run rclpy: {result.stderr.strip()[-500:]}"
    if said[-1] == "PROBE-STARTED":
        return ("a node started with ROS_SECURITY_STRATEGY=Enforce and no keys: this DDS "
                "does not enforce security")
    error = said[-1].removeprefix("PROBE-FAILED ")
    if SECURITY_MISSING in error:
        rmw = os.environ.get("RMW_IMPLEMENTATION") or "rmw_fastrtps_cpp"
        return f"no DDS security plugins here ({rmw}): {error}"
    return None


def main(argv: list[str] | None = None) -> int:
    """Write (or ``--check``) ``msg_configs/sros2/policy.xml``, or ``--probe`` security."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    parser.add_argument("--probe", action="store_true",
                        help="exit 1 (saying why) if this install cannot run SROS2")
    parser.add_argument("--namespace", default="",
                        help="for a stack in this namespace (with --out)")
    parser.add_argument("--out", type=Path, help="write here (default: the shipped file)")
    args = parser.parse_args(argv)
    if args.probe:
        why = security_unavailable()
        print(why or "DDS security is available here")
        return 1 if why else 0
    try:
        text = policy_xml(namespace=args.namespace)
    except ValueError as exc:
        parser.error(str(exc))
    if check_namespace(args.namespace) and args.out is None:
        parser.error("--namespace needs --out: the shipped policy is the root namespace's")
    path = args.out or config_dir() / POLICY_FILE
    if args.check:
        current = path.read_text() if path.exists() else ""
        print(f"{path}: {'up to date' if current == text else 'out of date'}")
        return 0 if current == text else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
