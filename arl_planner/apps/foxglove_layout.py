"""The shipped Foxglove layout, ``msg_configs/foxglove/arl_stack.json``, built with the Foxglove
SDK's typed layout classes (``foxglove.layouts``) from the stack's topic names.

    python -m arl_planner.apps.foxglove_layout            # rewrite the shipped file
    python -m arl_planner.apps.foxglove_layout --check    # exit 1 if it is out of date

The layout works on a bag and on the live view (``arl stack --foxglove``) alike: the 3D panel
draws in ``map`` following ``base_link`` (from ``/tf``) the road and traffic markers, the
route's centerline and checkpoints, the lidar and the side detector; plots show speed,
steering and throttle against time and the reward per episode (a user script turns the
outcome reports' strings into numbers); the planner's status (its policy version over time
too) and the adapter's decisions are tables; on the live view the Parameters panel shows the
planner's parameters and a button calls ``~/retrain``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import default_topics

LAYOUT_FILE = Path("foxglove") / "arl_stack.json"
"""Under ``msg_configs/``."""
EPISODE_TOPIC = "/arl_view/episode"
"""The user script's output: one numeric message per episode outcome."""

_EPISODE_SCRIPT = """\
// Episode outcomes arrive as diagnostic_msgs/DiagnosticArray with string values: this turns
// each into numbers the Plot panel can draw (one message per finished episode).
import { Input } from "./types";

export const inputs = ["%(outcome)s"];
export const output = "%(output)s";

type Output = {
  episode: number;
  reward: number;
  steps: number;
  route_completion: number;
  success: number;
};

export default function script(event: Input<"%(outcome)s">): Output {
  const values = event.message.status[0]?.values ?? [];
  const get = (key: string): string | undefined => values.find((v) => v.key === key)?.value;
  const number = (key: string): number => Number(get(key) ?? Number.NaN);
  return {
    episode: number("episode"),
    reward: number("reward"),
    steps: number("steps"),
    route_completion: number("route_completion"),
    success: get("outcome") === "success" ? 1 : 0,
  };
}
"""


def _value(topic: str, key: str) -> str:
    """The message path of a DiagnosticArray's value ``key``."""
    return f'{topic}.status[0].values[:]{{key=="{key}"}}.value'


def build_layout() -> fl.Layout:
    """The layout, from the names in ``msg_configs/topics.yaml``."""
    t = default_topics()
    three_d = fl.ThreeDeePanel(title="map, following base_link", config=fl.ThreeDeeConfig(
        follow_tf="base_link", fixed_frame="map", follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(distance=90.0, perspective=False, phi=0.0,
                                            target_offset=(0.0, 0.0, 0.0), theta_offset=90.0),
        scene=fl.BaseRendererSceneSettings(background_color="#2b2b2b", transforms=(
            fl.BaseRendererTransforms(show_label=False, axis_size=1.5))),
        topics={
            t.road_markers.name: fl.BaseRendererRosMarkerTopicSettings(visible=True),
            t.markers.name: fl.BaseRendererRosMarkerTopicSettings(visible=True),
            t.centerline.name: fl.BaseRendererPosesTopicSettings(
                visible=True, type="line", line_width=0.4, gradient=("#3fd26b", "#3fd26b")),
            t.checkpoints.name: fl.BaseRendererPosesTopicSettings(
                visible=True, type="arrow", arrow_scale=(2.0, 0.4, 0.4)),
            t.lidar.name: fl.BaseRendererLaserScanTopicSettings(
                visible=True, point_size=6.0, color_mode="flat", flat_color="#ff4757"),
            t.side.name: fl.BaseRendererLaserScanTopicSettings(
                visible=True, point_size=8.0, color_mode="flat", flat_color="#ff9f1c"),
            t.pose.name: fl.BaseRendererPoseTopicSettings(
                visible=True, type="arrow", arrow_scale=(4.5, 0.6, 0.6), color="#ff4757"),
        }))
    motion = fl.PlotPanel(title="speed, steering, throttle", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{t.odom.name}.twist.twist.linear.x", label="speed [m/s]",
                      color="#3fd26b"),
        fl.PlotSeries(value=f"{t.cmd_applied.name}.axes[0]", label="steering",
                      color="#ff9f1c", use_right_y_axis=True),
        fl.PlotSeries(value=f"{t.cmd_applied.name}.axes[1]", label="throttle",
                      color="#4b7bec", use_right_y_axis=True)],
        show_legend=True, legend_display="top", right_y_axis=fl.PlotRightAxis(
            label="command", min=-1.0, max=1.0)))
    reward = fl.PlotPanel(title="reward per episode", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{EPISODE_TOPIC}.reward", label="reward",
                             color="#3fd26b", show_line=True)],
        x_axis_val="custom", x_axis_path=fl.PlotXAxisPath(value=f"{EPISODE_TOPIC}.episode"),
        x_axis_label="episode", show_legend=False))
    version = fl.StateTransitionsPanel(title="policy version", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(
            value=_value(t.planner_status.name, "policy_version"), label="policy version"),
            fl.StateTransitionsSeries(
            value=_value(t.planner_status.name, "training_state"), label="training")]))
    tabs = fl.TabContainer(tabs=[
        fl.TabItem(title="planner", content=fl.TablePanel(
            title="planner status", config=fl.TableConfig(
                topic_path=f"{t.planner_status.name}.status[0].values"))),
        fl.TabItem(title="adapter", content=fl.TablePanel(
            title="adapter decisions", config=fl.TableConfig(
                topic_path=f"{t.adapter_decisions.name}.status[0]"))),
        fl.TabItem(title="parameters", content=fl.ParametersPanel()),
        fl.TabItem(title="retrain", content=fl.ServiceCallPanel(
            title="~/retrain (live view only)", config=fl.ServiceCallConfig(
                service_name=t.services["retrain"].name, request_payload="{}",
                button_text="retrain now"))),
    ])
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1.0, content=motion),
        fl.SplitItem(proportion=0.8, content=reward),
        fl.SplitItem(proportion=0.5, content=version),
        fl.SplitItem(proportion=1.2, content=tabs)])
    return fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1.6, content=three_d),
            fl.SplitItem(proportion=1.0, content=side)]),
        user_scripts={"episode_numbers": fl.UserScript(
            name="episode outcomes as numbers", source_code=_EPISODE_SCRIPT % {
                "outcome": t.episode_outcome.name, "output": EPISODE_TOPIC})})


def layout_json() -> str:
    """The layout as the shipped file holds it (indented, one trailing newline)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write (or ``--check``) ``msg_configs/foxglove/arl_stack.json``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = parser.parse_args(argv)
    path = config_dir() / LAYOUT_FILE
    text = layout_json()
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
