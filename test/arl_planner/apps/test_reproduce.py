"""arl reproduce on a tiny budget: trains, evaluates both modes and the references, writes the
tables and figures, and on a second call redoes nothing; the paired test is exact."""

import json
from dataclasses import asdict

import pytest

from arl_planner.apps import reproduce as repro
from arl_planner.apps.cli import main
from arl_planner.apps.experiment import same_training
from arl_planner.contract.config import ConfigError


@pytest.mark.parametrize(("a", "b", "want"), [
    ([True] * 5, [False] * 5, (5, 0, 0.0625)),  # 2 * 0.5^5
    ([True, False] * 3, [False, True] * 3, (3, 3, 1.0)),
    ([True] + [False] * 9, [False] + [True] * 9, (1, 9, 2 * 11 / 1024)),
    ([True, False], [True, False], (0, 0, 1.0)),
])
def test_mcnemar_exact(a, b, want):
    only_a, only_b, p = repro.mcnemar_p(a, b)
    assert (only_a, only_b) == want[:2] and p == pytest.approx(want[2])


def _report(driver: str, outcomes: dict[str, list[str]], first_map: int = 100_000) -> dict:
    return {"driver": driver, "scenarios": {s: {
        "steering_delta_mean": 0.1,
        "records": [{"map_seed": first_map + i, "outcome": o} for i, o in enumerate(out)]}
        for s, out in outcomes.items()}}


def test_compare_pairs_two_reports_map_by_map(tmp_path, capsys):
    ok, bad = "success", "crash_vehicle"
    a = _report("A", {"s1": [ok, ok, bad, ok], "s2": [ok, bad], "only-a": [ok]})
    b = _report("B", {"s1": [bad, ok, ok, bad], "s2": [bad, bad]})
    b["scenarios"]["s1"]["records"].reverse()  # paired by map, not by position
    result = repro.compare_reports(a, b)
    assert list(result["scenarios"]) == ["s1", "s2"]  # the scenarios both hold
    assert {k: result["scenarios"]["s1"][k] for k in ("maps", "success_a", "success_b",
                                                      "only_a", "only_b")} == {
        "maps": 4, "success_a": 0.75, "success_b": 0.5, "only_a": 2, "only_b": 1}
    assert result["all"] == {"maps": 6, "only_a": 3, "only_b": 1,
                             "p": repro.mcnemar_p([1, 1, 1, 0], [0, 0, 0, 1])[2]}
    with pytest.raises(ValueError, match=r"scenario s1: the reports ran other maps"):
        repro.compare_reports(a, _report("C", {"s1": [ok] * 4}, first_map=7))
    with pytest.raises(ValueError, match="the reports share no scenario"):
        repro.compare_reports(a, _report("C", {"s9": [ok]}))
    paths = tmp_path / "a.json", tmp_path / "b.json"
    for path, report in zip(paths, (a, b), strict=True):
        path.write_text(json.dumps(report))
    assert main(["compare", *map(str, paths)]) == 0
    assert json.loads(capsys.readouterr().out)["all"]["only_a"] == 3
    paths[1].write_text("{not json")
    assert main(["compare", *map(str, paths)]) == 2
    assert f"evaluation report {paths[1]} is not readable JSON" in capsys.readouterr().err
    paths[1].write_text("[1, 2]")
    assert main(["compare", *map(str, paths)]) == 2
    assert "has no 'scenarios': not an `arl eval` report" in capsys.readouterr().err


def test_run_models_divide_the_paper_budget():
    assert repro.run_model("m1", 1, "quarter").steps == 250_000
    assert repro.run_model("m4", 0, "quarter").steps == 500_000
    assert repro.run_model("m2", 0, "full").steps == 2_000_000
    assert repro.run_model("m2", 1, "full").seed == 1
    assert repro.run_model("m3", 0, "full").scenario == ("s1", "s2", "s3", "s4", "s5")
    with pytest.raises(ValueError, match="budget 'half' is unknown"):
        repro.run_model("m1", 0, "half")
    with pytest.raises(ValueError, match="recipe 'mine' is unknown"):
        repro.run_model("m1", 0, "quarter", "mine")


def test_our_recipe_takes_the_default_policys_training_changes_and_keeps_each_models_own():
    default = repro.load_model("default")
    for model in repro.MODELS:
        paper, ours = (repro.run_model(model, 1, "quarter", r) for r in repro.RECIPES)
        assert (ours.scenario_overrides, ours.td3, ours.eval_freq) == (
            default.scenario_overrides, default.td3, default.eval_freq)
        assert "reward" not in paper.scenario_overrides  # the authors' -50 penalties
        for kept in ("name", "steps", "seed", "training", "lateral_reward", "scenario"):
            assert getattr(ours, kept) == getattr(paper, kept), (model, kept)
    # The default policy's run is M4 of our recipe at the quarter budget, names aside.
    saved = json.loads(json.dumps(asdict(default)))  # as a run directory stores it
    assert same_training(saved, repro.run_model("m4", 0, "quarter", "ours"))


def test_each_ablation_differs_from_its_model_of_our_recipe_in_its_overrides_alone():
    ablations = repro.ablations()
    assert {"m3-penalty50", "m3-stall30s", "m3-paper-td3"} <= set(ablations)
    for name, ablation in ablations.items():
        model = asdict(repro.run_model(ablation.model, 1, "quarter", "ours"))
        changed = asdict(repro.run_model(name, 1, "quarter", "ours"))
        differs = {k for k in model if model[k] != changed[k]} - {"name", "description"}
        assert differs == set(ablation.overrides), name
        assert changed["name"] == name and changed["seed"] == 1
    penalty = repro.run_model("m3-penalty50", 0, "quarter", "ours")
    assert penalty.scenario_overrides["reward"]["crash_vehicle"] == -50.0
    assert penalty.scenario_overrides["episode"] == {"max_stall_steps": 100}  # ours kept
    assert repro.run_model("m3-paper-td3", 0, "quarter", "ours").td3_config().hidden == (400, 300)
    assert ("m3", "static", "m3-stall30s", "static") in repro.comparisons(["m3", "m3-stall30s"])
    with pytest.raises(ValueError, match="run it with recipe 'ours', not 'paper'"):
        repro.run_model("m3-penalty50", 0, "quarter", "paper")
    with pytest.raises(ValueError, match=r"model 'm9' is unknown, expected one of \['m1'"):
        repro.run_model("m9", 0, "quarter")


def test_a_bad_ablation_entry_names_its_field(tmp_path, monkeypatch):
    (tmp_path / "ablations.yaml").write_text("m3-x: {model: m7, description: x, overrides: {}}\n")
    monkeypatch.setattr(repro, "config_dir", lambda: tmp_path)
    repro.ablations.cache_clear()
    try:
        with pytest.raises(ConfigError, match=r"m3-x.*model.*m7"):
            repro.ablations()
    finally:
        repro.ablations.cache_clear()


def test_seed_counts_per_model():
    assert repro.seeds_per_model(2, ["m1", "m4"]) == {"m1": 2, "m4": 2}
    assert repro.seeds_per_model({"m4": 2, "m1": 1}, ["m1", "m4"]) == {"m1": 1, "m4": 2}
    with pytest.raises(ValueError, match=r"not among the models"):
        repro.seeds_per_model({"m1": 1, "m9": 1}, ["m1"])
    with pytest.raises(ValueError, match=r"no seed count for \['m4'\]"):
        repro.seeds_per_model({"m1": 1}, ["m1", "m4"])
    with pytest.raises(ValueError, match="seeds of m1 must be a positive integer, got 0"):
        repro.seeds_per_model(0, ["m1"])


def test_the_success_bars_span_the_seed_range_or_one_seeds_wilson_interval():
    one = {"seeds": 1, "success": 0.5, "success_seed_range": [0.5, 0.5],
           "success_ci95": [0.43, 0.57]}
    two = {"seeds": 2, "success": 0.5, "success_seed_range": [0.3, 0.7], "success_ci95": None}
    assert repro.success_interval(one) == (0.43, 0.57)
    assert repro.success_interval(two) == (0.3, 0.7)


def test_cli_reads_seed_counts(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "--seeds", "m1=two"])
    assert "'m1=two' is not a seed count" in capsys.readouterr().err


def test_reproduce_end_to_end_and_resumes(tmp_path, monkeypatch, capsys):
    # 1e6 / 4000 = 250 steps for M1: the whole pipeline in about a minute.
    monkeypatch.setattr(repro, "BUDGETS", {"quarter": 4000, "full": 1})
    args = ["reproduce", "--runs", str(tmp_path), "--seeds", "m1=1,m3=1", "--models", "m1",
            "m3", "--episodes", "2", "--threads", "1"]
    assert main(args) == 0
    root = tmp_path / "paper-quarter"
    results = root / "results"
    for name in ("results.md", "results.json", "success.png", "learning_curves.png"):
        assert (results / name).is_file(), name
    table = json.loads((results / "results.json").read_text())
    assert set(table["rows"]) == {"m1/static", "m1/adaptive", "m3/static", "m3/adaptive",
                                  "baseline", "expert"}
    assert table["rows"]["expert"]["s1"]["seeds"] == 1
    tests = {(t["a"], t["b"], t["scenario"]) for t in table["tests"]}
    assert ("m1/static", "m1/adaptive", "all") in tests
    assert ("m1/static", "m3/adaptive", "s5") in tests
    report = json.loads((root / "eval" / "m3-seed0-adaptive.json").read_text())
    assert report["adaptive"] is True and len(report["scenarios"]["s4"]["records"]) == 2
    markdown = (results / "results.md").read_text()
    assert "| m1 | static | 60 |" in markdown and "| expert | reference |" in markdown
    assert markdown.startswith("Recipe: paper. Budget: quarter")
    summary = json.loads((root / "m1-seed0" / "summary.json").read_text())
    assert summary["steps_trained"] == 250
    # Again: everything is there, so nothing is trained or evaluated.
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*.json") if "results" not in p.parts}
    capsys.readouterr()
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert json.loads(capsys.readouterr().out)["m1/static"]["s1"] >= 0
    # A finished run brought in without its logs (a shipped checkpoint): the table is still made.
    (root / "m3-seed0" / "evaluations.csv").unlink()
    assert main(args) == 0
    assert (results / "learning_curves.png").is_file()
