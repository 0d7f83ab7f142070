"""The ``main()`` every node shares: init, spin, clean shutdown, a clear exit on bad parameters."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, MutableMapping
from typing import TypeVar

import rclpy
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from arl_planner.contract.config import ConfigError

_NodeT = TypeVar("_NodeT", bound=Node)

DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
SAFE_DISCOVERY = "LOCALHOST"
"""Every entry point discovers only on this machine unless the user set the range: a node
started alone, from the launch file, by ``arl stack`` or by a colcon executable. Open it up
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (and ``ROS_STATIC_PEERS`` for other hosts)."""


def default_discovery(env: MutableMapping[str, str] = os.environ) -> str:
    """Set the discovery range to localhost in ``env`` unless it is set; return the range."""
    if not env.get(DISCOVERY_RANGE):
        env[DISCOVERY_RANGE] = SAFE_DISCOVERY
    return env[DISCOVERY_RANGE]


CLOCK_REMAP = ("--ros-args", "-r", "/clock:=clock")
"""Appended to every node's arguments by :func:`run_node`: rclpy's time source subscribes to
the absolute ``/clock``; this rule moves it to ``clock`` in the node's namespace, where the
stack's bridge publishes its sim time (``/car1/clock``). In the root namespace it maps
``/clock`` to itself. A ``/clock`` rule of the caller's comes first, so it wins."""


def own_context(domain_id: int | None) -> Context:
    """An initialised rclpy context of its own on ``domain_id`` (None: the environment's), with
    no signal handlers (the caller keeps its own); end it with ``rclpy.try_shutdown(context=)``.
    What ``arl stack``, ``arl retrain``, ``arl bag play`` and the benches run their own node on."""
    default_discovery()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    return context


def spin_forgiving(node: Node, executor: Executor) -> None:
    """Spin ``node`` on ``executor`` until shutdown. rclpy re-raises a callback's exception out
    of spin, which would end the node: one bad message must not stop the stack, so it is logged
    (at most once a second) and dropped."""
    while rclpy.ok(context=executor.context):
        try:
            executor.spin_once(timeout_sec=0.5)
        except ExternalShutdownException:
            raise
        except Exception as exc:  # any callback failure, by design
            if not rclpy.ok(context=executor.context):
                raise
            node.get_logger().error(f"a callback raised {exc!r}; dropped, the node goes on",
                                    throttle_duration_sec=1.0)


def run_node(name: str, make: Callable[[], _NodeT], args: list[str] | None = None,
             spin: Callable[[_NodeT, Executor], None] = spin_forgiving,
             ros_signals: bool = True) -> None:
    """Create a node with ``make`` and spin it until shutdown.

    Args:
        name: Node name, for the error message.
        make: Builds the node (after ``rclpy.init``).
        args: ROS arguments (default: ``sys.argv``), with :data:`CLOCK_REMAP` after them.
        spin: How to spin it on its executor, one ``SingleThreadedExecutor`` for the node's
            lifetime (``rclpy.spin_once(node)`` adds and removes the node each call, so its
            wait set is rebuilt every time); default: spin until shutdown, logging
            and dropping an exception a callback raises instead of ending the node.
        ros_signals: Whether rclpy handles SIGINT and SIGTERM (shutting the context down);
            False for a node that installed its own handlers.

    Raises:
        SystemExit: With code 2 when a parameter or file is invalid, after logging why.
    """
    default_discovery()
    args = [*(sys.argv if args is None else args), *CLOCK_REMAP]
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.ALL if ros_signals
               else SignalHandlerOptions.NO)
    node = None
    code = 0
    try:
        node = make()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # When SIGINT shuts the context down mid-take, rclpy can raise a bare RuntimeError
        # from its executor ("Unable to convert call argument"); only then is it a clean stop.
        if rclpy.ok():
            raise
    except (InvalidParameterValueException, ConfigError, OSError, ValueError) as exc:
        print(f"{name}: cannot start: {exc}", file=sys.stderr)  # a bad parameter
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        raise SystemExit(code)
