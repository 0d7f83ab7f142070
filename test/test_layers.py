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


MAX_MODULE_LINES = 500
"""The longest a module of the stack may be: a longer one does more than one job."""


def _file_graph() -> dict[str, set[str]]:
    """Module -> the stack's modules it imports (an import of a name in a module counts as one
    of the module; ``from package import module`` as one of that module)."""
    known = {m for m, _ in _modules()}
    graph = {}
    for module, path in _modules():
        targets = set()
        for name in _imports(path):
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                targets.add(name)
        graph[module] = targets
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_two_files_import_each_other_even_through_others():
    assert _cycles(_file_graph()) == []


def test_the_cycle_check_catches_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize(("module", "path"), _modules(), ids=lambda v: str(v))
def test_every_module_does_one_job_in_at_most_500_lines(module, path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_MODULE_LINES, f"{module} has {lines} lines, more than {MAX_MODULE_LINES}"
