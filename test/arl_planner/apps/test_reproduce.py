"""arl reproduce on a tiny budget: trains, evaluates both modes and the references, writes the
tables and figures, and on a second call redoes nothing; the paired test is exact."""

import json

import pytest

from arl_planner.apps import reproduce as repro
from arl_planner.apps.cli import main


@pytest.mark.parametrize(("a", "b", "want"), [
    ([True] * 5, [False] * 5, (5, 0, 0.0625)),  # 2 * 0.5^5
    ([True, False] * 3, [False, True] * 3, (3, 3, 1.0)),
    ([True] + [False] * 9, [False] + [True] * 9, (1, 9, 2 * 11 / 1024)),
    ([True, False], [True, False], (0, 0, 1.0)),
])
def test_mcnemar_exact(a, b, want):
    only_a, only_b, p = repro.mcnemar_p(a, b)
    assert (only_a, only_b) == want[:2] and p == pytest.approx(want[2])


def test_run_models_divide_the_paper_budget():
    assert repro.run_model("m1", 1, "quarter").steps == 250_000
    assert repro.run_model("m4", 0, "quarter").steps == 500_000
    assert repro.run_model("m2", 0, "full").steps == 2_000_000
    assert repro.run_model("m2", 1, "full").seed == 1
    assert repro.run_model("m3", 0, "full").scenario == ("s1", "s2", "s3", "s4", "s5")
    with pytest.raises(ValueError, match="budget 'half' is unknown"):
        repro.run_model("m1", 0, "half")


def test_reproduce_end_to_end_and_resumes(tmp_path, monkeypatch, capsys):
    # 1e6 / 4000 = 250 steps for M1: the whole pipeline in about a minute.
    monkeypatch.setattr(repro, "BUDGETS", {"quarter": 4000, "full": 1})
    args = ["reproduce", "--runs", str(tmp_path), "--seeds", "1", "--models", "m1", "m3",
            "--episodes", "2", "--threads", "1"]
    assert main(args) == 0
    root = tmp_path / "quarter"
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
    summary = json.loads((root / "m1-seed0" / "summary.json").read_text())
    assert summary["steps_trained"] == 250
    # Again: everything is there, so nothing is trained or evaluated.
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*.json") if "results" not in p.parts}
    capsys.readouterr()
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert json.loads(capsys.readouterr().out)["m1/static"]["s1"] >= 0
