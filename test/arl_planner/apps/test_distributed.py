"""Evaluation and training on Ray (apps/distributed.py) on a two-node cluster of this machine
(ray.cluster_utils.Cluster: a head and a second node, 1 CPU each, small object stores): a sweep
runs on both nodes and its records are the serial ones bit for bit; a worker killed mid-sweep
loses nothing (Ray retries its task); a training task killed mid-run continues from the run's
last checkpoint and ends as the uninterrupted run; --workers 1 never imports Ray. Skipped, with
the reason, only when Ray cannot start here."""

import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from arl_planner.apps import distributed as dist
from arl_planner.apps.cli import main
from arl_planner.apps.distributed import evaluate
from arl_planner.apps.experiment import train_model
from arl_planner.apps.model_variants import load_model
from arl_planner.apps.ray_session import check_backend

SCENARIOS = ["straight", "s1"]
MAPS = 4
STORE = 80 * 2 ** 20  # bytes: near Ray's minimum object store


@pytest.fixture(scope="module")
def cluster():
    """A head and a second node on this machine, 1 CPU each, with token authentication on
    (a token of its own: nodes and this driver read it from the environment)."""
    env = pytest.MonkeyPatch()
    env.setenv("RAY_AUTH_MODE", "token")
    env.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    env.delenv("RAY_ADDRESS", raising=False)
    try:
        from ray.cluster_utils import Cluster

        started = Cluster(initialize_head=True, head_node_args={
            "num_cpus": 1, "object_store_memory": STORE, "include_dashboard": False})
        started.add_node(num_cpus=1, object_store_memory=STORE)
        started.wait_for_nodes()
    except Exception as exc:  # no Ray, or it cannot start on this machine
        env.undo()
        pytest.skip(f"Ray cannot start a local cluster here: {type(exc).__name__}: {exc}")
    from ray._raylet import AuthenticationMode, get_authentication_mode

    assert get_authentication_mode() == AuthenticationMode.TOKEN
    yield started
    import ray

    ray.shutdown()  # a driver still connected (a test that failed mid-sweep) blocks shutdown
    started.shutdown()
    env.undo()


@pytest.fixture(scope="module")
def serial():
    return evaluate("default", SCENARIOS, MAPS, adaptive=False, progress=False)


def _workers_of(cluster, title: str) -> list[int]:
    """Worker processes of this cluster (children of its raylets) now running ``title``."""
    raylets = {info.process.pid for node in cluster.list_all_nodes()
               for info in node.all_processes.get("raylet", [])}
    found = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            cmdline = Path(entry.path, "cmdline").read_bytes().decode(errors="replace")
            ppid = int(Path(entry.path, "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid in raylets and cmdline.startswith(f"ray::{title}"):
            found.append(int(entry.name))
    return found


def _kill_one_while(cluster, title: str, running: threading.Thread, ready=lambda: True,
                    timeout: float = 240.0) -> int:
    """SIGKILL one worker running ``title`` once ``ready()``, while ``running`` goes on."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and running.is_alive():
        pids = _workers_of(cluster, title) if ready() else []
        if pids:
            os.kill(pids[0], signal.SIGKILL)
            return pids[0]
        time.sleep(0.01)
    raise AssertionError(f"no worker ran {title} while the work went on")


def _gone(pid: int, timeout: float = 10.0) -> bool:
    """Whether ``pid`` has exited (reaped, or a zombie awaiting its parent)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.05)
    return False


def _in_thread(work) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def run():
        try:
            box["result"] = work()
        except BaseException as exc:  # handed to the test's thread
            box["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, box


def _joined(thread: threading.Thread, box: dict, timeout: float = 300.0):
    # Generous: a liveness bound, not a timing; a loaded 2-core machine runs a retried
    # training task and its serial twin several times slower.
    thread.join(timeout)
    assert not thread.is_alive(), "the work did not finish"
    if "error" in box:
        raise box["error"]
    return box["result"]


def test_a_sweep_on_two_nodes_gives_the_serial_records(cluster, serial):
    report = evaluate("default", SCENARIOS, MAPS, adaptive=False, progress=False,
                      ray_address=cluster.address, chunk=1)
    assert report["scenarios"] == serial["scenarios"]  # every record, rate and mean
    assert {k: report[k] for k in serial if k != "scenarios"} == {
        k: v for k, v in serial.items() if k != "scenarios"}
    work = report["distributed"]
    assert work["tasks"] == len(SCENARIOS) * MAPS and work["chunk"] == 1
    assert len(work["episodes_per_node"]) == 2, work  # both nodes drove episodes
    assert sum(work["episodes_per_node"].values()) == len(SCENARIOS) * MAPS


def test_a_filtered_sweep_gives_the_serial_filtered_records(cluster):
    serial = evaluate("baseline", ["s1"], 2, steering_alpha=0.5, progress=False)
    report = evaluate("baseline", ["s1"], 2, steering_alpha=0.5, progress=False,
                      ray_address=cluster.address, chunk=1)
    assert report["steering_alpha"] == 0.5 and report["driver"] == serial["driver"]
    assert report["scenarios"] == serial["scenarios"]
    assert report["scenarios"] != evaluate("baseline", ["s1"], 2, progress=False)["scenarios"]


def test_a_worker_killed_mid_sweep_loses_nothing(cluster, serial):
    thread, box = _in_thread(lambda: evaluate(
        "default", SCENARIOS, MAPS, adaptive=False, progress=False,
        ray_address=cluster.address, chunk=2))
    killed = _kill_one_while(cluster, "_eval_task", thread)
    report = _joined(thread, box)
    assert _gone(killed)
    assert report["scenarios"] == serial["scenarios"]
    assert sum(report["distributed"]["episodes_per_node"].values()) == len(SCENARIOS) * MAPS


def test_adaptive_is_one_chunk_per_scenario_unless_told(cluster):
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the task's
    try:
        want = evaluate("default", ["straight"], MAPS, adaptive=True, progress=False)
    finally:
        torch.set_num_threads(threads)
    whole = evaluate("default", ["straight"], MAPS, adaptive=True, progress=False,
                     ray_address=cluster.address)
    assert whole["distributed"]["chunk"] == MAPS
    assert whole["scenarios"] == want["scenarios"]
    split = evaluate("default", ["straight"], MAPS, adaptive=True, progress=False,
                     ray_address=cluster.address, chunk=2)["scenarios"]["straight"]
    chunks = split["adaptive"]["chunks"]
    assert [(c["start"], c["stop"], c["seed"]) for c in chunks] == [(0, 2, 0), (2, 4, 2)]
    assert [r["map_seed"] for r in split["records"]] == [
        r["map_seed"] for r in want["scenarios"]["straight"]["records"]]


def test_a_training_run_killed_on_ray_resumes_from_its_checkpoint(cluster, tmp_path,
                                                                   tiny_model):
    model = load_model(str(tiny_model(tmp_path / "tiny.yaml", steps=2000, training="static")))
    out = tmp_path / "runs" / "tiny-seed0"
    run = dist.TrainRun("tiny-seed0", model, out)
    thread, box = _in_thread(lambda: dist.train_runs(
        [run], address=cluster.address, threads=1, checkpoint_every_s=0, log=lambda _m: None))
    _kill_one_while(cluster, "_train_task", thread,
                    ready=lambda: (out / "resume" / "state.json").is_file())
    got = _joined(thread, box)["tiny-seed0"]
    log = (out / "train.log").read_text()
    assert log.count("--- node") == 2, log  # the task ran again, after its worker died
    want = train_model(model, tmp_path / "serial", threads=1)
    for key in ("steps_trained", "episodes", "train_avg_reward", "best_eval_reward",
                "last_eval", "model_config"):
        assert got[key] == want[key], key
    assert not (out / "resume").exists()


def test_a_task_that_does_not_see_the_runs_directory_refuses(tmp_path):
    marker = tmp_path / dist.RUNS_MARKER
    marker.write_text("the driver's")
    with pytest.raises(ValueError, match="does not see the runs directory"):
        dist.check_shared_runs(str(marker), "another driver's", "node-x")
    dist.check_shared_runs(str(marker), "the driver's", "node-x")


def test_workers_one_is_serial_and_never_imports_ray():
    code = ("import sys; from arl_planner.apps.distributed import evaluate; "
            "r = evaluate('default', ['straight'], 1, adaptive=False, progress=False, "
            "workers=1); assert 'distributed' not in r; "
            "assert 'ray' not in sys.modules, 'ray imported'; print('serial')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 0 and out.stdout.strip() == "serial", out.stderr[-2000:]


def test_the_command_line_refuses_bad_ray_arguments(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--workers", "2", "--ray-address", "auto"])
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["reproduce", "--workers", "0"])
    assert "0 is not positive" in capsys.readouterr().err
    with pytest.raises(ValueError, match="the cluster's CPUs decide"):
        check_backend(2, "auto")


def test_reproduce_on_a_local_ray_gives_the_serial_table(tmp_path, monkeypatch):
    import json

    from arl_planner.apps import reproduce as repro

    # M1 trains 1e6 / 4000 = 250 steps; every evaluation on two maps of the straight road.
    monkeypatch.setattr(repro, "BUDGETS", {"quarter": 4000, "full": 1})
    monkeypatch.setattr(repro, "SCENARIOS", ("straight",))
    args = ["reproduce", "--seeds", "1", "--models", "m1", "--episodes", "2", "--threads", "1"]
    tables = {}
    for name, extra in (("serial", []), ("ray", ["--workers", "2"])):
        assert main([*args, "--runs", str(tmp_path / name), *extra]) == 0
        tables[name] = json.loads((tmp_path / name / "paper-quarter" / "results" /
                                   "results.json").read_text())
    assert tables["ray"] == tables["serial"]
    report = json.loads((tmp_path / "ray" / "paper-quarter" / "eval" /
                         "m1-seed0-adaptive.json").read_text())
    assert report["distributed"]["chunk"] == 2  # an adaptive evaluation: one chunk
    assert (tmp_path / "ray" / "paper-quarter" / "m1-seed0" / "train.log").is_file()
