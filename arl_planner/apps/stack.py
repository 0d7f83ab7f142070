"""``arl stack`` and ``arl retrain`` for pip installs (no ``ros2 launch`` / ``ros2 service``):
start the three nodes as processes on one ROS domain, report outcomes, stop cleanly."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arl_planner.bag.bag import check_run_name, default_run_name
from arl_planner.contract.config import config_dir
from arl_planner.ros.node_main import default_discovery

RECORDER = ("arl_recorder", "arl_planner.bag.recorder_node", "arl_recorder.yaml")
NODES = (("sim_bridge", "arl_sim_bridge.bridge_node", "sim_bridge.yaml"),
         ("arl_planner", "arl_planner.ros.planner_node", "arl_planner.yaml"),
         ("arl_adapter", "arl_planner.ros.adapter_node", "arl_adapter.yaml"))
FOXGLOVE = ("arl_foxglove", "arl_planner.ros.foxglove_node", "arl_foxglove.yaml")
"""The live view (``arl stack --foxglove``): subscribes only while a client watches, so the
bridge's subscriber counts leave it out."""
LOCALHOST = ("127.0.0.1", "localhost", "::1")
BRIDGE_EXIT_TIMEOUT = 20.0
"""After the last episode: how long [s] the bridge may take to see its last messages
acknowledged (its own wait is at most 5 s for listeners and 10 s for acknowledgements)."""


def isolated_domain_id() -> int:
    """A ROS domain in 10..99 derived from the process id (separate runs rarely collide)."""
    return 10 + os.getpid() % 90


def ros_env(domain_id: int) -> dict[str, str]:
    """This process's environment with the domain set, and discovery kept on this machine
    unless the user set its range (:func:`~arl_planner.ros.node_main.default_discovery`)."""
    if not 0 <= domain_id <= 101:
        raise ValueError(f"ROS domain id {domain_id} is out of range, expected 0..101")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1")
    default_discovery(env)
    return env


@dataclass
class StackOptions:
    """What ``arl stack`` runs."""

    scenario: str = "s1"
    policy: str = "default"
    episodes: int = 3
    seed: int = 0
    mode: str = "lockstep"
    domain_id: int | None = None
    with_adapter: bool = True
    record: bool = False
    """Record the run with the recorder node (``arl stack`` does by default)."""
    bag_dir: Path = Path("bags")
    run: str = field(default_factory=default_run_name)
    """Bag name: the run is recorded to ``bag_dir/run``."""
    params: dict[str, dict[str, str]] = field(default_factory=dict)
    """Extra ``-p name:=value`` per node name."""
    foxglove: int | None = None
    """Serve the live view to Foxglove on this WebSocket port (None: no live view)."""
    foxglove_host: str = "127.0.0.1"
    """Where the live view binds; any address but localhost is allowed explicitly by this."""

    @property
    def bag(self) -> Path | None:
        """Where the run is recorded (None without recording)."""
        return self.bag_dir / self.run if self.record else None


def node_commands(options: StackOptions) -> list[tuple[str, list[str]]]:
    """(node name, argv) of every node, with its parameter file and the options; the recorder
    (when recording) comes first."""
    # Lockstep waits for the recorder's and this process's subscriptions too, and the planner
    # for the recorder's /arl/cmd subscription: nothing is lost.
    own = {"sim_bridge": {"scenario": options.scenario, "seed": str(options.seed),
                          "mode": options.mode, "episode_limit": str(options.episodes),
                          "min_frame_subscribers": str(1 + options.record),
                          "min_step_subscribers": str(2 + options.record),
                          "min_outcome_subscribers": str(1 + options.with_adapter
                                                         + options.record)},
           "arl_planner": {"policy": options.policy,
                           "min_cmd_subscribers": str(1 + options.record)},
           "arl_adapter": {"policy": options.policy},
           "arl_recorder": {"bag_dir": str(options.bag_dir), "run": check_run_name(options.run)},
           "arl_foxglove": {"port": str(options.foxglove), "host": options.foxglove_host,
                            "allow_remote": str(options.foxglove_host not in LOCALHOST).lower()}}
    commands = []
    for name, module, params_file in (((RECORDER,) if options.record else ()) + NODES
                                      + ((FOXGLOVE,) if options.foxglove is not None else ())):
        if name == "arl_adapter" and not options.with_adapter:
            continue
        argv = [sys.executable, "-m", module, "--ros-args", "--params-file",
                str(config_dir() / "params" / params_file)]
        for key, value in {**own[name], **options.params.get(name, {})}.items():
            argv += ["-p", f"{key}:={value}"]
        commands.append((name, argv))
    return commands


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with(parent: int) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets SIGTERM (its clean stop: the recorder finalises its
    bag) when ``parent`` dies, even by ``kill -9``. Linux only; elsewhere it does nothing."""
    def arm() -> None:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:  # the parent died before the prctl: no signal will come
            os.kill(os.getpid(), signal.SIGTERM)
    return arm


class Processes:
    """Child processes in their own sessions, so that signals reach them only through us, and
    which get SIGTERM when this process dies (``PR_SET_PDEATHSIG``), so none outlives it."""

    def __init__(self, commands: list[tuple[str, list[str]]], env: dict[str, str],
                 log_dir: Path | None = None) -> None:
        self.env = env
        self.log_dir = log_dir
        self.children: dict[str, subprocess.Popen] = {}
        self.start(commands)

    def start(self, commands: list[tuple[str, list[str]]]) -> None:
        """Start ``(name, argv)`` children."""
        for name, argv in commands:
            out = (open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed at exit
                   if self.log_dir else None)
            self.children[name] = subprocess.Popen(argv, env=self.env, stdout=out,
                                                   stderr=subprocess.STDOUT if out else None,
                                                   start_new_session=True,
                                                   preexec_fn=_die_with(os.getpid()))

    def exited(self) -> dict[str, int]:
        """Children that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.children.items() if p.poll() is not None}

    def stop(self, timeout: float = 10.0, *, sig: int = signal.SIGINT,
             last: tuple[str, ...] = (RECORDER[0],)) -> dict[str, int]:
        """Send ``sig`` to every child (to those in ``last`` once the others have exited, so
        that the recorder gets everything), wait up to ``timeout`` s each round, then kill;
        return the exit codes."""
        for names in ([n for n in self.children if n not in last],
                      [n for n in self.children if n in last]):
            procs = [self.children[n] for n in names if self.children[n].poll() is None]
            for proc in procs:
                proc.send_signal(sig)
            deadline = time.monotonic() + timeout
            for proc in procs:
                try:
                    proc.wait(max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        return {n: p.returncode for n, p in self.children.items()}


def run_stack(options: StackOptions, *, echo: Callable[[str], None] = print,
              log_dir: Path | None = None) -> dict:
    """Run the stack until the bridge's episode limit or a signal; return a summary.

    Each episode outcome is echoed as it arrives.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from arl_planner.contract.topics import default_topics
    from arl_planner.rl.metrics import EpisodeBuilder, summarise
    from arl_planner.ros import ros_io
    from arl_planner.ros.node_main import own_context

    domain = isolated_domain_id() if options.domain_id is None else options.domain_id
    env = ros_env(domain)
    stop_signal: list[int] = []
    previous = {s: signal.signal(s, lambda num, _f: stop_signal.append(num))
                for s in (signal.SIGINT, signal.SIGTERM)}
    outcomes: list[dict[str, str]] = []
    start = time.monotonic()
    context = own_context(domain)
    # Subscribe before the nodes start, so that discovery is done before the first outcome.
    node = rclpy.create_node("arl_stack", context=context)
    spec = default_topics().episode_outcome

    episodes = EpisodeBuilder()  # the live metrics, computed as arl bag eval computes them

    def on_outcome(msg: DiagnosticArray) -> None:
        values = ros_io.diagnostic_values(msg)
        outcomes.append(values)
        episodes.outcome(values)
        echo(f"episode {values.get('episode')}: {values.get('outcome')}  reward "
             f"{float(values.get('reward', 'nan')):.2f}  steps {values.get('steps')}  "
             f"route {100 * float(values.get('route_completion', 'nan')):.1f} %")

    # Deep histories: a moment's stall of this process must not cost a report.
    node.create_subscription(DiagnosticArray, spec.name, on_outcome,
                             ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))
    step_spec = default_topics().episode_step
    steps: dict[str, float] = {"count": 0}  # the stepping rate, from the reports' arrivals

    def on_step(msg: DiagnosticArray) -> None:
        episodes.step(ros_io.diagnostic_values(msg), ros_io.from_time(msg.header.stamp))
        steps["last"] = time.monotonic()
        steps.setdefault("first", steps["last"])
        steps["count"] += 1

    node.create_subscription(DiagnosticArray, step_spec.name, on_step,
                             ros_io.qos_profile(step_spec.qos, min_depth=ros_io.BURST_DEPTH))
    procs = Processes([], env, log_dir)
    commands = node_commands(options)
    try:
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if options.record:  # the recorder's subscriptions exist before anything is published
            procs.start(commands[:1])
            commands = commands[1:]
            _wait_for_recorder(node, executor, procs, lambda: bool(stop_signal))
        if not stop_signal:  # interrupted while the recorder started: nothing else to run
            procs.start(commands)
        while not stop_signal and len(outcomes) < options.episodes:
            executor.spin_once(timeout_sec=0.1)
            if procs.exited():
                break
        # The bridge may exit right after its last outcome, and the last step report travels
        # on another topic: give the messages a moment to land.
        grace = time.monotonic() + 2.0
        while (not stop_signal and (len(outcomes) < options.episodes or not episodes.complete)
               and time.monotonic() < grace):
            executor.spin_once(timeout_sec=0.05)
        early = procs.exited()
        # The bridge exits by itself once every subscriber (the recorder too) acknowledged its
        # last messages; stopping it earlier could cut a retransmission short.
        bridge = procs.children.get(NODES[0][0])
        deadline = time.monotonic() + BRIDGE_EXIT_TIMEOUT
        while (not stop_signal and len(outcomes) >= options.episodes and bridge is not None
               and bridge.poll() is None and time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        codes = procs.stop(sig=stop_signal[0] if stop_signal else signal.SIGINT)  # forwarded
        node.destroy_node()
    finally:
        if any(p.poll() is None for p in procs.children.values()):
            procs.stop()
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    counts = Counter(o.get("outcome") for o in outcomes)
    rewards = [float(o["reward"]) for o in outcomes if "reward" in o]
    try:
        metrics: dict | str = summarise(episodes.records(), dt=episodes.dt or 0.1)
    except ValueError as exc:  # lost step reports: no metrics rather than wrong ones
        metrics = str(exc)
    return {"scenario": options.scenario, "policy": options.policy, "mode": options.mode,
            "domain_id": domain, "episodes": len(outcomes), "outcomes": dict(counts),
            "reward_mean": sum(rewards) / len(rewards) if rewards else None,
            "metrics": metrics, "bag": str(options.bag) if options.bag else None,
            "steps_per_s": round((steps["count"] - 1) / (steps["last"] - steps["first"]), 1)
            if steps["count"] > 1 else None,
            "wall_s": round(time.monotonic() - start, 2),
            "interrupted_by": signal.Signals(stop_signal[0]).name if stop_signal else None,
            "exited_early": {n: c for n, c in early.items() if n != "sim_bridge" or c},
            "exit_codes": codes}


def _wait_for_recorder(node: Any, executor: Any, procs: Processes,
                       stopped: Callable[[], bool], timeout: float = 30.0) -> None:
    """Spin until the recorder's subscriptions are known here (or it exits, or a signal).

    Raises:
        RuntimeError: If the recorder exits or its subscriptions do not appear in time.
    """
    from arl_planner.contract.topics import default_topics

    odom = default_topics().odom.name  # this process does not subscribe to it itself
    deadline = time.monotonic() + timeout
    while not stopped() and node.count_subscribers(odom) == 0:
        if procs.exited():
            raise RuntimeError(f"the recorder exited with code {procs.exited()} before "
                               "recording (see its log)")
        if time.monotonic() > deadline:
            raise RuntimeError(f"the recorder's subscriptions did not appear within {timeout} s")
        executor.spin_once(timeout_sec=0.05)


def retrain(domain_id: int, *, updates: int | None = None, timeout: float = 10.0,
            session_timeout: float = 3600.0) -> dict[str, Any]:
    """Force a training session on the planner of ``domain_id`` and wait for its end.

    Sets the planner's ``retrain.updates`` first when ``updates`` is given (through its
    standard parameter service, which checks the range), calls ``~/retrain``, then follows the
    planner's status until the session has ended.

    Returns:
        ``{"success", "message"}``, the planner's answer, when it refused; else the session's
        result ``{"success", "message" (with the critic loss), "policy_version",
        "updates_done" (the planner's total), "seconds"}``.

    Raises:
        TimeoutError: If a service does not appear or answer within ``timeout`` s, or the
            session does not end within ``session_timeout`` s.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from arl_planner.contract.topics import default_topics
    from arl_planner.ros import ros_io
    from arl_planner.ros.node_main import own_context

    topics = default_topics()
    context = own_context(domain_id)
    try:
        node = rclpy.create_node("arl_retrain_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        statuses: list[dict[str, str]] = []
        spec = topics.planner_status
        node.create_subscription(DiagnosticArray, spec.name,
                                 lambda m: statuses.append(ros_io.diagnostic_values(m)),
                                 ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))

        def call(srv_type: Any, name: str, request: Any) -> Any:
            client = node.create_client(srv_type, name)
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name} is not available on ROS domain "
                                   f"{domain_id} after {timeout} s (is the planner running "
                                   "there?)")
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=timeout)
            if not future.done():
                raise TimeoutError(f"service {name} did not answer within {timeout} s")
            return future.result()

        if updates is not None:
            param = Parameter("retrain.updates", Parameter.Type.INTEGER, updates)
            answer = call(SetParameters, topics.services["planner_set_parameters"].name,
                          SetParameters.Request(parameters=[param.to_parameter_msg()])).results[0]
            if not answer.successful:
                return {"success": False,
                        "message": f"retrain.updates {updates} refused: {answer.reason}"}

        def fingerprint(status: dict[str, str]) -> tuple[str | None, ...]:
            return tuple(status.get(k) for k in ("policy_version", "last_session",
                                                 "updates_done"))

        wait = time.monotonic() + 3.0  # the planner's latched status, before the call
        while not statuses and time.monotonic() < wait:
            executor.spin_once(timeout_sec=0.1)
        before = fingerprint(statuses[-1]) if statuses else None
        seen = len(statuses)
        start = time.monotonic()
        response = call(Trigger, topics.services["retrain"].name, Trigger.Request())
        if not response.success:
            return {"success": False, "message": str(response.message)}
        # The planner publishes its status as the session starts and as it ends.
        deadline = start + session_timeout
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            new = statuses[seen:]
            if new and new[-1].get("training_state") != "training" and (
                    any(s.get("training_state") == "training" for s in new)
                    or fingerprint(new[-1]) != before):
                last = new[-1]
                return {"success": last.get("training_state") == "idle",
                        "message": last.get("last_session", ""),
                        "policy_version": int(last.get("policy_version", -1)),
                        "updates_done": int(last.get("updates_done", 0)),
                        "seconds": round(time.monotonic() - start, 3)}
        raise TimeoutError(f"the training session did not end within {session_timeout} s")
    finally:
        rclpy.try_shutdown(context=context)
