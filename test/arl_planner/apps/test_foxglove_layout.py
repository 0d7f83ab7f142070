"""The shipped Foxglove layout: current with its builder, and naming only topics that exist."""

from __future__ import annotations

import json
import re
from typing import Any

from arl_planner.apps import foxglove_layout
from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import default_topics


def _panels(node: Any) -> list[dict[str, Any]]:
    if isinstance(node, dict):
        found = [node] if node.get("type") == "panel" else []
        return found + [p for value in node.values() for p in _panels(value)]
    if isinstance(node, list):
        return [p for value in node for p in _panels(value)]
    return []


def test_the_shipped_file_is_what_the_builder_writes() -> None:
    shipped = (config_dir() / foxglove_layout.LAYOUT_FILE).read_text()
    assert shipped == foxglove_layout.layout_json(), \
        "run python -m arl_planner.apps.foxglove_layout to rewrite it"
    assert foxglove_layout.main(["--check"]) == 0


def test_the_panels_ask_for_what_the_issue_lists() -> None:
    layout = json.loads(foxglove_layout.layout_json())
    panels = {p["panelType"]: p for p in _panels(layout["content"])}
    assert {"ThreeDee", "Plot", "StateTransitions", "Table", "Parameters",
            "ServiceCall"} <= set(panels)
    three_d = panels["ThreeDee"]["config"]
    assert (three_d["followTf"], three_d["fixedFrame"]) == ("base_link", "map")
    t = default_topics()
    assert {t.road_markers.name, t.markers.name, t.centerline.name, t.checkpoints.name,
            t.lidar.name} <= set(three_d["topics"])
    text = json.dumps(layout)
    for path in ("/arl/ego/odom.twist.twist.linear.x", "/arl/ego/cmd_applied.axes[0]",
                 "/arl/ego/cmd_applied.axes[1]", f"{foxglove_layout.EPISODE_TOPIC}.reward",
                 "policy_version", t.adapter_decisions.name, t.services["retrain"].name):
        assert path in text, path


def test_every_topic_named_is_one_of_the_stack_or_the_script_output() -> None:
    text = foxglove_layout.layout_json()
    named = set(re.findall(r'"(/[a-z_]+(?:/[a-z_]+)+)', text)) | set(
        re.findall(r"(/arl[a-z_/]*)\.", text))
    t = default_topics()
    known = ({s.name for s in t.topics.values()} | {s.name for s in t.services.values()}
             | {foxglove_layout.EPISODE_TOPIC})
    assert named and named <= known, named - known
