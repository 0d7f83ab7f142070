"""Node parameters, declared from one source.

Every default lives in ``msg_configs/params/<node name>.yaml``, the same file ``arl stack`` and
the launch file pass as ``--params-file``; the node that reads a parameter says here, beside
its code, what it means and its range (a :class:`Param` per name). Declaring refuses a file
whose parameters differ from the node's, so a default can be changed in one place only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from arl_planner.contract.config import ConfigError, config_dir, is_kind, load_yaml

SET_BY_ROS = ("use_sim_time",)
"""Parameters rclpy declares itself: the files may set them, the nodes do not declare them."""


@dataclass(frozen=True)
class Param:
    """What one parameter means and which values it takes; its default is in the YAML file.

    Attributes:
        description: One line for ``ros2 param describe``.
        lo: Least value of a number (with ``hi``: the range rclpy enforces on every set).
        hi: Greatest value of a number.
        read_only: Set only where the node starts, never by a caller on the domain.
        computed: For a default the YAML cannot hold (a list derived from another file):
            returns it; the file must then leave the parameter out.
    """

    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    computed: Callable[[], Any] | None = None

    def descriptor(self, default: Any) -> ParameterDescriptor:
        """The rclpy descriptor, with an integer or floating-point range as the default is."""
        descriptor = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if (self.lo is None) != (self.hi is None):
            raise ConfigError(f"{self.description!r}: a range needs both lo and hi")
        if self.lo is None or self.hi is None:
            return descriptor
        if is_kind(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(self.lo),
                                                     to_value=int(self.hi), step=1)]
        elif is_kind(default, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(self.lo),
                                                                  to_value=float(self.hi))]
        else:
            raise ConfigError(f"{self.description!r}: a range needs a number, default "
                              f"{default!r}")
        return descriptor


def node_key(node_name: str) -> str:
    """The key of ``node_name``'s section in its parameter file: ``/**/<node_name>``, which rcl
    applies to the node in any namespace (a plain ``<node_name>`` key matches only the node in
    the root namespace, so a namespaced planner would lose ``use_sim_time``)."""
    return f"/**/{node_name}"


def defaults(node_name: str) -> dict[str, Any]:
    """The defaults of ``node_name``'s parameters, from ``msg_configs/params/<node_name>.yaml``
    (the parameters rclpy declares itself left out), under :func:`node_key` (or the plain node
    name).

    Raises:
        ConfigError: For a missing file, or one without ``/**/<node_name>: ros__parameters:``.
    """
    path = config_dir() / "params" / f"{node_name}.yaml"
    data = load_yaml(path)
    values = data.get(node_key(node_name), data.get(node_name, {}))
    values = values.get("ros__parameters") if isinstance(values, dict) else None
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: expected '{node_key(node_name)}: ros__parameters:' with a "
                          "mapping of parameter defaults")
    return {name: value for name, value in values.items() if name not in SET_BY_ROS}


def declare(node: Node, params: Mapping[str, Param]) -> None:
    """Declare every parameter of ``params`` on ``node``, its default from the node's YAML file.

    Raises:
        ConfigError: When the file and ``params`` do not name the same parameters, or a
            range does not fit its default.
    """
    name = node.get_name()
    values = defaults(name)
    computed = {key for key, param in params.items() if param.computed is not None}
    expected = set(params) - computed
    if set(values) != expected:
        raise ConfigError(
            f"msg_configs/params/{name}.yaml: parameters {sorted(values)}, expected "
            f"{sorted(expected)} (missing {sorted(expected - set(values))}, unknown "
            f"{sorted(set(values) - expected)}; computed defaults: {sorted(computed)})")
    for key, param in params.items():
        default = param.computed() if param.computed is not None else values[key]
        node.declare_parameter(key, default, param.descriptor(default))
