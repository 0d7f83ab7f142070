"""Safe network defaults: discovery stays on this machine unless the user set its range."""

import ast
from pathlib import Path

from arl_planner.ros.node_main import DISCOVERY_RANGE, default_discovery

ROOT = Path(__file__).resolve().parents[3]


def test_discovery_defaults_to_localhost_and_keeps_the_users_choice():
    env: dict[str, str] = {}
    assert default_discovery(env) == "LOCALHOST" and env[DISCOVERY_RANGE] == "LOCALHOST"
    env = {DISCOVERY_RANGE: ""}
    assert default_discovery(env) == "LOCALHOST"
    env = {DISCOVERY_RANGE: "SUBNET"}
    assert default_discovery(env) == "SUBNET"


def test_every_entry_point_sets_the_default_before_rclpy_init():
    # Nodes (python -m, colcon executables) go through run_node, the CLI's own nodes through
    # own_context: both call default_discovery before rclpy.init. The launch file sets it too.
    tree = ast.parse((ROOT / "arl_planner" / "ros" / "node_main.py").read_text())
    for fn in (n for n in tree.body if isinstance(n, ast.FunctionDef)
               and n.name in ("run_node", "own_context")):
        calls = [c.func for c in ast.walk(fn) if isinstance(c, ast.Call)]
        names = [getattr(f, "id", None) or getattr(f, "attr", None) for f in calls]
        assert names.index("default_discovery") < names.index("init"), fn.name
    assert "SetEnvironmentVariable(DISCOVERY_RANGE, SAFE_DISCOVERY)" in (
        ROOT / "launch" / "arl_stack.launch.py").read_text()
