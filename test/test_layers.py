"""The layers import one way: contract <- rl <- ros <- bag <- apps (docs/architecture.md, "The
layers"). arl_sim_bridge imports only the contract, plus the ROS layer for its node and its
markers; only apps import the simulator. Read from the source with ast, function-level imports
included, so an arrow that runs the wrong way fails here."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RANK = {"contract": 0, "rl": 1, "ros": 2, "bag": 3, "apps": 4}
"""A layer imports only the layers of lower rank (bags read and write ROS messages)."""
SIM_MAY_USE_ROS = {"bridge_node", "markers"}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "arl_sim_bridge":
        return "sim"
    if parts[0] == "arl_planner" and len(parts) > 1 and parts[1] in RANK:
        return parts[1]
    return None


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return {n for n in names if n.startswith(("arl_planner", "arl_sim_bridge"))}


def _modules() -> list[tuple[str, Path]]:
    found = []
    for path in sorted([*(ROOT / "arl_planner").rglob("*.py"),
                        *(ROOT / "arl_sim_bridge").rglob("*.py")]):
        rel = path.relative_to(ROOT).with_suffix("")
        found.append((".".join(rel.parts), path))
    return found


def _wrong_way(module: str, imported: str) -> bool:
    source, target = _layer(module), _layer(imported)
    if target is None or source == target:
        return False
    if source == "sim":
        stem = module.split(".")[-1]
        return not (target == "contract" or (target == "ros" and stem in SIM_MAY_USE_ROS))
    if source is None:  # arl_planner/__init__.py
        return True
    if target == "sim":
        return source != "apps"
    return RANK[target] >= RANK[source]


def test_every_module_sits_in_a_layer():
    loose = [m for m, _ in _modules() if _layer(m) is None and m != "arl_planner.__init__"]
    assert not loose, f"modules outside the layers: {loose}"


@pytest.mark.parametrize(("module", "path"), _modules(), ids=lambda v: str(v))
def test_imports_run_one_way(module, path):
    wrong = sorted(i for i in _imports(path) if _wrong_way(module, i))
    assert not wrong, f"{module} ({_layer(module)}) imports {wrong} against the layers"


def test_the_check_catches_a_wrong_arrow():
    assert _wrong_way("arl_planner.rl.td3", "arl_planner.ros.ros_io")
    assert _wrong_way("arl_planner.contract.frame", "arl_planner.rl.td3")
    assert _wrong_way("arl_planner.rl.metrics", "arl_sim_bridge.reward")
    assert _wrong_way("arl_sim_bridge.env", "arl_planner.rl.td3")
    assert not _wrong_way("arl_planner.apps.cli", "arl_sim_bridge.env")
    assert not _wrong_way("arl_sim_bridge.bridge_node", "arl_planner.ros.node_main")
