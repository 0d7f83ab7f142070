"""ament_python package of the ARL stack: one package, ``arl_planner``, two Python packages."""

from pathlib import Path

from setuptools import setup

PACKAGE = "arl_planner"
HERE = Path(__file__).parent
LAYERS = ("contract", "rl", "ros", "bag", "apps")  # arl_planner's subpackages


def _tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries that install ``folder`` under share/<package>/, keeping its layout."""
    entries: dict[str, list[str]] = {}
    for path in sorted((HERE / folder).rglob("*")):
        if path.is_file():
            rel = path.relative_to(HERE)
            entries.setdefault(f"share/{PACKAGE}/{rel.parent}", []).append(str(rel))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE, *(f"{PACKAGE}.{layer}" for layer in LAYERS), "arl_sim_bridge"],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *_tree("msg_configs"),
        *_tree("launch"),
    ],
    package_data={PACKAGE: ["policies/*/*", "REVISION"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ARL maintainers",
    maintainer_email="arl-maintainers@example.org",
    description="Adaptive-RL (TD3) local path planning on highway-env as ROS 2 Jazzy nodes.",
    license="MIT",
    entry_points={
        "console_scripts": [
            "arl = arl_planner.apps.cli:main",
            "sim_bridge_node = arl_sim_bridge.bridge_node:main",
            "planner_node = arl_planner.ros.planner_node:main",
            "adapter_node = arl_planner.ros.adapter_node:main",
            "recorder_node = arl_planner.bag.recorder_node:main",
            "foxglove_node = arl_planner.ros.foxglove_node:main",
        ],
    },
)
