"""arl shift on a tiny budget: both arms meet the same maps, the rolling curve is right, the
results are written and reused, and without --policy it trains model 3 first."""

import json

import pytest

from arl_planner.apps import reproduce as repro
from arl_planner.apps import shift
from arl_planner.apps.cli import main
from arl_planner.apps.experiment import train_model
from arl_planner.apps.model_variants import load_model


def test_deploys_both_arms_on_the_same_maps_and_reuses_them(tmp_path, capsys, tiny_model):
    tiny_model(tmp_path / "tiny.yaml", steps=300, eval_freq=300)
    train_model(load_model(tmp_path / "tiny.yaml"), tmp_path / "tiny", threads=1)
    args = ["shift", "--policy", str(tmp_path / "tiny" / "last"), "--deploy", "straight",
            "--seeds", "2", "--episodes", "4", "--window", "2", "--runs", str(tmp_path),
            "--threads", "1"]
    assert main(args) == 0
    root = tmp_path / "shift"
    reports = {(m, k): json.loads((root / "eval" / f"straight-{m}-seed{k}.json").read_text())
               for m in ("static", "adaptive") for k in (0, 1)}
    maps = {key: [r["map_seed"] for r in rep["scenarios"]["straight"]["records"]]
            for key, rep in reports.items()}
    assert len(set(map(tuple, maps.values()))) == 1 and len(maps["static", 0]) == 4
    assert reports["adaptive", 1]["adaptive"] and not reports["static", 1]["adaptive"]
    assert reports["static", 1]["seed"] == shift.SEED_STRIDE
    result = json.loads((root / "results" / "shift.json").read_text())
    assert result["train"] == "straight"  # read from the checkpoint
    assert len(result["arms"]["adaptive"]["rolling"]) == 2
    assert len(result["arms"]["adaptive"]["rolling"][0]) == 4
    assert 0 <= result["test"]["p"] <= 1
    assert (root / "results" / "shift.png").is_file()
    assert "| adaptive |" in (root / "results" / "shift.md").read_text()
    stamps = {p: p.stat().st_mtime_ns for p in (root / "eval").glob("*.json")}
    capsys.readouterr()
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert set(json.loads(capsys.readouterr().out)) == {"static", "adaptive", "test"}


def test_without_a_policy_it_trains_model_3_on_the_training_scenario(tmp_path, monkeypatch):
    monkeypatch.setattr(repro, "BUDGETS", {"quarter": 5000, "full": 1})  # 200 steps
    result = shift.shift_experiment(tmp_path, train="straight", deploy="straight", seeds=1,
                                    episodes=2, threads=1)
    summary = json.loads((tmp_path / "shift" / "m3-straight-seed0" / "summary.json")
                         .read_text())
    assert summary["model_config"]["scenario"] == "straight"
    assert summary["model_config"]["td3"] == load_model("default").td3  # our recipe
    assert result["policy"].endswith("m3-straight-seed0/last")


def test_bad_counts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="seeds, episodes and window must be positive"):
        shift.shift_experiment(tmp_path, policy="default", episodes=0)
