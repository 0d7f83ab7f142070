"""arl train / arl eval end to end on tiny budgets: files, resume, adaptive evaluation, CLI."""

import json

import numpy as np
import pytest

from arl_planner.apps.cli import main
from arl_planner.apps.evaluation import deploys_adaptively, format_table, make_driver
from arl_planner.apps.evaluation import evaluate_here as evaluate
from arl_planner.apps.experiment import train_model
from arl_planner.apps.model_variants import load_model
from arl_planner.apps.ship import ship_policy
from arl_planner.rl.checkpoint import load_agent


@pytest.fixture(scope="module")
def run(tmp_path_factory, tiny_model):
    root = tmp_path_factory.mktemp("run")
    tiny_model(root / "tiny.yaml")
    model = load_model(root / "tiny.yaml")
    summary = train_model(model, root / "out", threads=1, command=["arl", "train", "tiny"])
    return root, model, summary


def test_run_directory(run):
    root, _, summary = run
    out = root / "out"
    for name in ("progress.csv", "evaluations.csv", "learning_curve.png", "summary.json",
                 "best/policy.json", "last/actor.safetensors", "last/optim.safetensors"):
        assert (out / name).is_file(), name
    assert summary["steps"] == 400 and summary["episodes"] >= 1
    assert len((out / "evaluations.csv").read_text().splitlines()) == 3  # header + 2 evals
    policy = json.loads((out / "last" / "policy.json").read_text())
    assert policy["steps_trained"] == 400
    assert policy["metadata"]["command"] == "arl train tiny"
    assert policy["metadata"]["model"]["seed"] == 0
    assert policy["metadata"]["git_revision"]
    assert policy["metadata"]["scenario_overrides"] == {"reward": {"lateral": True}}


def test_resume_continues_the_step_count(run, tmp_path):
    root, _, _ = run
    longer = load_model(root / "tiny.yaml", {"steps": 600})
    summary = train_model(longer, tmp_path / "resumed", resume=root / "out" / "last", threads=1)
    assert summary["steps"] == 200 and summary["steps_trained"] == 600
    _, info = load_agent(tmp_path / "resumed" / "last", expected_layout_hash=None)
    assert info.steps_trained == 600
    with pytest.raises(ValueError, match="already has 600 steps"):
        train_model(longer, tmp_path / "again", resume=tmp_path / "resumed" / "last")


def test_a_finished_run_answers_for_its_configuration_whatever_its_name(run):
    root, _, summary = run
    renamed = load_model(root / "tiny.yaml", {"name": "m4", "description": "another name"})
    assert train_model(renamed, root / "out") == summary  # nothing trained again
    other = load_model(root / "tiny.yaml", {"lateral_reward": False})
    with pytest.raises(ValueError, match="holds a finished run of another model configuration"):
        train_model(other, root / "out")


def test_static_and_adaptive_evaluation(run):
    root, _, _ = run
    static = evaluate(root / "out" / "last", ["straight"], 2, adaptive=False, progress=False)
    result = static["scenarios"]["straight"]
    assert result["episodes"] == 2
    assert [r["map_seed"] for r in result["records"]] == [100_000, 100_001]
    assert sum(o["count"] for o in result["outcomes"].values()) == 2
    assert "adaptive" not in result
    # A model with training: adaptive is evaluated adaptively unless told otherwise, and an
    # adaptive evaluation repeats exactly.
    adaptive = evaluate(root / "out" / "last", ["straight"], 2, progress=False)
    assert adaptive["adaptive"] is True
    again = evaluate(root / "out" / "last", ["straight"], 2, adaptive=True, progress=False)
    assert again["scenarios"] == adaptive["scenarios"]
    stats = adaptive["scenarios"]["straight"]["adaptive"]
    assert stats["sessions"] == len(stats["log"])
    assert all(entry["rule"] in {"significant_drop", "subtle_drop", "batch_cycle"}
               for entry in stats["log"])
    assert "straight" in format_table(adaptive)


def test_a_steering_alpha_filters_what_the_driver_commands_and_the_report_says_so():
    from arl_sim_bridge.env import ArlDrivingEnv

    raw, filtered = make_driver("baseline"), make_driver("baseline", steering_alpha=0.25)
    assert filtered.name == "pure-pursuit baseline, steering alpha 0.25"
    env = ArlDrivingEnv("s1")
    obs, _ = env.reset(seed=0)
    for action in ([0.8, 0.5], [-0.6, 0.2], [0.1, 1.0]):
        obs, *_ = env.step(np.array(action, dtype=np.float32))
        wanted, applied = raw.act(env, obs), env.last_frame().cmd_applied[0]
        assert applied == pytest.approx(action[0])
        got = filtered.act(env, obs)
        assert got[0] == pytest.approx(applied + 0.25 * (wanted[0] - applied))
        assert got[1] == pytest.approx(wanted[1])
    report = evaluate("baseline", ["straight"], 1, steering_alpha=0.25, progress=False)
    assert report["steering_alpha"] == 0.25 and report["driver"] == filtered.name
    assert evaluate("baseline", ["straight"], 1, progress=False)["steering_alpha"] == 1.0


def test_cli_eval_writes_json_and_plot(run, tmp_path, capsys):
    root, _, _ = run
    code = main(["eval", "--policy", str(root / "out" / "best"), "--scenarios", "straight",
                 "--episodes", "1", "--json", str(tmp_path / "r.json"),
                 "--plot", str(tmp_path / "r.png"), "--quiet"])
    assert code == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["scenarios"]["straight"]["episodes"] == 1
    assert (tmp_path / "r.png").stat().st_size > 1000
    assert "success" in capsys.readouterr().out


def test_cli_reports_a_bad_checkpoint_without_a_traceback(tmp_path, capsys):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "policy.json").write_text("{not json")
    (tmp_path / "bad" / "actor.safetensors").write_bytes(b"")
    assert main(["eval", "--policy", str(tmp_path / "bad"), "--static", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is not valid JSON" in err and "Traceback" not in err, err


def test_cli_reports_bad_input(tmp_path, capsys):
    assert main(["eval", "--policy", str(tmp_path / "nope")]) == 2
    assert "no checkpoint directory" in capsys.readouterr().err
    assert main(["eval", "--policy", "baseline", "--steering-alpha", "1.5"]) == 2
    assert "steering alpha 1.5 is not a number in (0, 1]" in capsys.readouterr().err
    assert main(["train", "--model", "m9"]) == 2
    assert "unknown model 'm9'" in capsys.readouterr().err


def test_ship_makes_a_checkpoint_a_shipped_policy_in_its_mode(run, tmp_path):
    root, _, _ = run
    last = root / "out" / "last"
    report = tmp_path / "static.json"
    report.write_text(json.dumps({"adaptive": False, "scenarios": {"s1": {}}}))
    (tmp_path / "m3").mkdir()
    (tmp_path / "m3" / "stale.json").write_text("{}")  # the policy it replaces
    shipped = ship_policy(last, "m3", mode="static", reports={"static": report}, root=tmp_path)
    assert deploys_adaptively(last) and not deploys_adaptively(shipped)  # the model is adaptive
    assert sorted(p.name for p in shipped.iterdir()) == sorted(
        [p.name for p in last.iterdir()] + ["eval_static.json"])
    assert json.loads((shipped / "eval_static.json").read_text())["adaptive"] is False
    load_agent(shipped, expected_layout_hash=None)  # trainable: the adaptive mode needs it all


def test_cli_ship_names_a_missing_checkpoint(tmp_path, capsys):
    assert main(["ship", str(tmp_path / "none"), "m3", "--mode", "static"]) == 2
    assert f"checkpoint directory {tmp_path / 'none'} does not exist" in capsys.readouterr().err


@pytest.mark.parametrize(("name", "mode", "report", "match"), [
    ("m9", "static", None, r"policy name 'm9' is not a shipped name"),
    ("m3", "fast", None, r"mode 'fast' is unknown"),
    ("m3", "static", {"adaptive": True, "scenarios": {}}, r"is of adaptive=True, given as the "
     r"static evaluation"),
    ("m3", "static", {"episodes": 2}, r"has no 'scenarios'"),
    ("m3", "static", {"adaptive": False, "steering_alpha": 0.7, "scenarios": {}},
     r"is of steering alpha 0.7, expected the policy as it drives \(1\)"),
])
def test_ship_refuses_bad_input_by_name(run, tmp_path, name, mode, report, match):
    root, _, _ = run
    reports = {}
    if report is not None:
        (tmp_path / "r.json").write_text(json.dumps(report))
        reports = {"static": tmp_path / "r.json"}
    with pytest.raises(ValueError, match=match):
        ship_policy(root / "out" / "last", name, mode=mode, reports=reports, root=tmp_path)
    assert not (tmp_path / "m3").exists()
