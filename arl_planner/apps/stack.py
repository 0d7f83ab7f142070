"""``arl stack`` and ``arl retrain`` for pip installs (no ``ros2 launch`` / ``ros2 service``):
start the three nodes as processes on one ROS domain, report outcomes, stop cleanly.

A stack may run in a ROS namespace (``--namespace car1``: every node gets ``-r __ns:=/car1``,
so every topic, service and parameter is under ``/car1``), and ``--stacks N`` runs N
independent stacks side by side on one domain, in ``car1`` ... ``carN``
(:func:`split_stacks`), each with its own bag and summary."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from arl_planner.bag.bag import check_run_name, default_run_name
from arl_planner.contract.config import config_dir
from arl_planner.contract.topics import check_namespace, namespaced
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
    held_out: bool = False
    """Drive ``arl eval``'s held-out maps in order, so the two can be compared map by map."""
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
    namespace: str = ""
    """The stack's ROS namespace (``car1`` or ``/car1``; empty: the root namespace, whose
    names are exactly topics.yaml's). With ``stacks`` > 1: the prefix of the stacks'
    namespaces (empty: ``car``)."""
    stacks: int = 1
    """How many independent stacks to run side by side (:func:`split_stacks`)."""

    @property
    def bag(self) -> Path | None:
        """Where the run is recorded (None without recording)."""
        return self.bag_dir / self.run if self.record else None


def split_stacks(options: StackOptions) -> list[StackOptions]:
    """The options of each stack ``options`` asks for. One stack: ``options`` itself, its
    namespace made absolute. ``stacks`` = N > 1: stack ``i`` (1..N) runs in namespace
    ``<namespace or car><i>`` with seed ``seed + i - 1`` (other maps per car), records to
    ``<run>-<namespace>`` (``/car1`` -> ``run-car1``, ``/fleet/car1`` -> ``run-fleet.car1``)
    and serves its live view on ``foxglove + i - 1``.

    Raises:
        ValueError: For fewer than one stack or a namespace that is not a ROS namespace.
    """
    if options.stacks < 1:
        raise ValueError(f"stacks={options.stacks}, expected at least 1")
    if options.stacks == 1:
        return [replace(options, namespace=check_namespace(options.namespace))]
    prefix = options.namespace.rstrip("/") or "car"
    out = []
    for i in range(1, options.stacks + 1):
        ns = check_namespace(f"{prefix}{i}")
        out.append(replace(options, namespace=ns, stacks=1, seed=options.seed + i - 1,
                           run=check_run_name(f"{options.run}-{ns.strip('/').replace('/', '.')}"),
                           foxglove=None if options.foxglove is None
                           else options.foxglove + i - 1))
    return out


def process_name(options: StackOptions, node: str) -> str:
    """The name ``arl stack`` gives the process of ``node`` of a stack (its log is
    ``<log_dir>/<name>.log``): the node name, under the namespace's path when there is one
    (``car1/sim_bridge``)."""
    ns = check_namespace(options.namespace)
    return f"{ns.strip('/')}/{node}" if ns else node


def node_commands(options: StackOptions) -> list[tuple[str, list[str]]]:
    """(node name, argv) of every node, with its parameter file and the options; the recorder
    (when recording) comes first."""
    # Lockstep waits for the recorder's and this process's subscriptions too, and the planner
    # for the recorder's /arl/cmd subscription: nothing is lost.
    own = {"sim_bridge": {"scenario": options.scenario, "seed": str(options.seed),
                          "held_out": str(options.held_out).lower(),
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
    ns = check_namespace(options.namespace)
    commands = []
    for name, module, params_file in (((RECORDER,) if options.record else ()) + NODES
                                      + ((FOXGLOVE,) if options.foxglove is not None else ())):
        if name == "arl_adapter" and not options.with_adapter:
            continue
        argv = [sys.executable, "-m", module, "--ros-args", "--params-file",
                str(config_dir() / "params" / params_file)]
        if ns:  # every name under it; the nodes' time source follows ns/clock (node_main)
            argv += ["-r", f"__ns:={ns}"]
        for key, value in {**own[name], **options.params.get(name, {})}.items():
            argv += ["-p", f"{key}:={value}"]
        commands.append((process_name(options, name), argv))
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
            log = self.log_dir / f"{name}.log" if self.log_dir else None
            if log is not None:
                log.parent.mkdir(parents=True, exist_ok=True)  # car1/sim_bridge.log
            out = open(log, "w") if log else None  # noqa: SIM115 - closed at exit
            self.children[name] = subprocess.Popen(argv, env=self.env, stdout=out,
                                                   stderr=subprocess.STDOUT if out else None,
                                                   start_new_session=True,
                                                   preexec_fn=_die_with(os.getpid()))

    def exited(self) -> dict[str, int]:
        """Children that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.children.items() if p.poll() is not None}

    def stop(self, timeout: float = 10.0, *, sig: int = signal.SIGINT,
             last: tuple[str, ...] | list[str] = (RECORDER[0],)) -> dict[str, int]:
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


class _Heard:
    """What ``arl stack`` hears of one stack: its outcomes (echoed as they arrive) and step
    reports, subscribed under its namespace, and the live metrics of them."""

    def __init__(self, options: StackOptions, node: Any, echo: Callable[[str], None]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from arl_planner.contract.topics import default_topics
        from arl_planner.rl.metrics import EpisodeBuilder
        from arl_planner.ros import ros_io
        from arl_planner.ros.guard import CallbackGuard

        self.options = options
        self.outcomes: list[dict[str, str]] = []
        self.episodes = EpisodeBuilder()  # the live metrics, computed as arl bag eval does
        self.steps: dict[str, float] = {"count": 0}  # the stepping rate, from the arrivals
        ns = options.namespace
        said = f"{ns}: " if ns else ""
        topics = default_topics()

        def on_outcome(msg: DiagnosticArray) -> None:
            values = ros_io.diagnostic_values(msg, "episode_outcome")
            # Read first: a report that does not parse raises before it is counted.
            reward, route = (float(values.get(k, "nan")) for k in ("reward", "route_completion"))
            self.episodes.outcome(values)
            self.outcomes.append(values)
            echo(f"{said}episode {values.get('episode')}: {values.get('outcome')}  reward "
                 f"{reward:.2f}  steps {values.get('steps')}  route {100 * route:.1f} %")

        def on_step(msg: DiagnosticArray) -> None:
            self.episodes.step(ros_io.diagnostic_values(msg, "episode_step"),
                               ros_io.from_time(msg.header.stamp))
            self.steps["last"] = time.monotonic()
            self.steps.setdefault("first", self.steps["last"])
            self.steps["count"] += 1

        # Deep histories: a moment's stall of this process must not cost a report. Guarded:
        # a malformed report is dropped and said (once a second), and arl stack goes on.
        self.guard = CallbackGuard(node)
        for spec, callback in ((topics.episode_outcome, on_outcome),
                               (topics.episode_step, on_step)):
            name = namespaced(spec.name, ns)
            node.create_subscription(DiagnosticArray, name, self.guard.wrap(name, callback),
                                     ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))

    @property
    def done(self) -> bool:
        """Every episode's outcome has arrived."""
        return len(self.outcomes) >= self.options.episodes

    def summary(self, domain: int, early: dict[str, int], codes: dict[str, int],
                stop_signal: list[int], wall_s: float) -> dict[str, Any]:
        """The stack's summary (what ``arl stack`` prints for one stack)."""
        from arl_planner.rl.metrics import summarise

        options, outcomes, steps = self.options, self.outcomes, self.steps
        counts = Counter(o.get("outcome") for o in outcomes)
        rewards = [float(o["reward"]) for o in outcomes if "reward" in o]
        try:
            metrics: dict | str = summarise(self.episodes.records(),
                                            dt=self.episodes.dt or 0.1)
        except ValueError as exc:  # lost step reports: no metrics rather than wrong ones
            metrics = str(exc)
        own = {process: node for node, process in self.processes(codes).items()}
        return {"scenario": options.scenario, "policy": options.policy, "mode": options.mode,
                "domain_id": domain, "namespace": options.namespace or None,
                "episodes": len(outcomes), "outcomes": dict(counts),
                "reward_mean": sum(rewards) / len(rewards) if rewards else None,
                "metrics": metrics, "bag": str(options.bag) if options.bag else None,
                "steps_per_s": round((steps["count"] - 1) / (steps["last"] - steps["first"]),
                                     1) if steps["count"] > 1 else None,
                "wall_s": wall_s,
                "interrupted_by": signal.Signals(stop_signal[0]).name if stop_signal else None,
                "exited_early": {own[n]: c for n, c in early.items()
                                 if n in own and (own[n] != "sim_bridge" or c)},
                "exit_codes": {own[n]: c for n, c in codes.items() if n in own}}

    def processes(self, names: Any) -> dict[str, str]:
        """Node name -> process name of this stack's processes among ``names``."""
        return {node: name for node in (RECORDER[0], *(n[0] for n in NODES), FOXGLOVE[0])
                if (name := process_name(self.options, node)) in names}


def run_stack(options: StackOptions, *, echo: Callable[[str], None] = print,
              log_dir: Path | None = None) -> dict:
    """Run the stack (or ``options.stacks`` stacks side by side, :func:`split_stacks`) until
    each bridge's episode limit or a signal; return a summary.

    Each episode outcome is echoed as it arrives (prefixed with its stack's namespace, when it
    has one). One stack gives its summary; several give ``{"stacks": {namespace: summary},
    "episodes" (all of them), "domain_id", "wall_s", "interrupted_by"}``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from arl_planner.contract.topics import default_topics
    from arl_planner.ros.node_main import own_context

    stacks = split_stacks(options)
    domain = isolated_domain_id() if options.domain_id is None else options.domain_id
    env = ros_env(domain)
    stop_signal: list[int] = []
    previous = {s: signal.signal(s, lambda num, _f: stop_signal.append(num))
                for s in (signal.SIGINT, signal.SIGTERM)}
    start = time.monotonic()
    context = own_context(domain)
    # Subscribe before the nodes start, so that discovery is done before the first outcome.
    node = rclpy.create_node("arl_stack", context=context)
    heard = [_Heard(stack, node, echo) for stack in stacks]
    procs = Processes([], env, log_dir)
    commands = [node_commands(stack) for stack in stacks]
    recorders = [process_name(stack, RECORDER[0]) for stack in stacks if stack.record]
    try:
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if options.record:  # the recorders' subscriptions exist before anything is published
            procs.start([c[0] for c in commands])
            commands = [c[1:] for c in commands]
            odom = default_topics().odom.name  # this process does not subscribe to it itself
            _wait_for_recorder(node, executor, procs, lambda: bool(stop_signal),
                               topics=[namespaced(odom, s.namespace) for s in stacks])
        if not stop_signal:  # interrupted while the recorder started: nothing else to run
            procs.start([c for stack_commands in commands for c in stack_commands])

        def over(h: _Heard) -> bool:  # all its outcomes, or one of its processes has exited
            return h.done or any(procs.children[n].poll() is not None
                                 for n in h.processes(procs.children).values())

        while not stop_signal and not all(over(h) for h in heard):
            executor.spin_once(timeout_sec=0.1)
        # The bridge may exit right after its last outcome, and the last step report travels
        # on another topic: give the messages a moment to land.
        grace = time.monotonic() + 2.0
        while (not stop_signal and any(not h.done or not h.episodes.complete for h in heard)
               and time.monotonic() < grace):
            executor.spin_once(timeout_sec=0.05)
        early = procs.exited()
        # Each bridge exits by itself once every subscriber (the recorder too) acknowledged
        # its last messages; stopping it earlier could cut a retransmission short.
        bridges = [(h, procs.children.get(process_name(h.options, NODES[0][0])))
                   for h in heard]
        deadline = time.monotonic() + BRIDGE_EXIT_TIMEOUT
        while (not stop_signal and any(h.done and b is not None and b.poll() is None
                                       for h, b in bridges)
               and time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        codes = procs.stop(sig=stop_signal[0] if stop_signal else signal.SIGINT,  # forwarded
                           last=recorders)
        node.destroy_node()
    finally:
        if any(p.poll() is None for p in procs.children.values()):
            procs.stop(last=recorders)
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    wall_s = round(time.monotonic() - start, 2)
    summaries = [h.summary(domain, early, codes, stop_signal, wall_s) for h in heard]
    if options.stacks == 1:
        return summaries[0]
    return {"stacks": {s["namespace"]: s for s in summaries}, "domain_id": domain,
            "episodes": sum(s["episodes"] for s in summaries), "wall_s": wall_s,
            "interrupted_by": signal.Signals(stop_signal[0]).name if stop_signal else None}


def _wait_for_recorder(node: Any, executor: Any, procs: Processes,
                       stopped: Callable[[], bool], timeout: float = 30.0, *,
                       topics: list[str]) -> None:
    """Spin until the recorders' subscriptions to ``topics`` (one odometry topic per stack)
    are known here (or one exits, or a signal).

    Raises:
        RuntimeError: If a recorder exits or its subscriptions do not appear in time.
    """
    deadline = time.monotonic() + timeout
    while not stopped() and any(node.count_subscribers(t) == 0 for t in topics):
        if procs.exited():
            raise RuntimeError(f"the recorder exited with code {procs.exited()} before "
                               "recording (see its log)")
        if time.monotonic() > deadline:
            raise RuntimeError(f"the recorder's subscriptions did not appear within {timeout} s")
        executor.spin_once(timeout_sec=0.05)


def retrain(domain_id: int, *, updates: int | None = None, timeout: float = 10.0,
            session_timeout: float = 3600.0, namespace: str = "") -> dict[str, Any]:
    """Force a training session on the planner of ``domain_id`` (in ``namespace``: that
    stack's, ``/car1/arl_planner``) and wait for its end.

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
    ns = check_namespace(namespace)
    where = f"ROS domain {domain_id}" + (f", namespace {ns}" if ns else "")
    context = own_context(domain_id)
    try:
        node = rclpy.create_node("arl_retrain_client", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        statuses: list[dict[str, str]] = []
        spec = topics.planner_status
        node.create_subscription(DiagnosticArray, namespaced(spec.name, ns),
                                 lambda m: statuses.append(ros_io.diagnostic_values(m)),
                                 ros_io.qos_profile(spec.qos, min_depth=ros_io.BURST_DEPTH))

        def call(srv_type: Any, name: str, request: Any) -> Any:
            name = namespaced(name, ns)
            client = node.create_client(srv_type, name)
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name} is not available on {where} after "
                                   f"{timeout} s (is the planner running there?)")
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
