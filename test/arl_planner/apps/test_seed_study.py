"""`arl seeds`' statistics: the IQM, the stratified bootstrap, the worst seed, the table."""

import json

import numpy as np
import pytest

from arl_planner.apps.seed_study import format_markdown, iqm, stratified_bootstrap, summarise_seeds


def _report(success: float, collision: float, delta: float = 0.01) -> dict:
    rates = {"success": {"rate": success}, "crash_vehicle": {"rate": collision},
             "out_of_road": {"rate": 1 - success - collision}}
    return {"scenarios": {s: {"outcomes": rates, "steering_delta_mean": delta,
                              "speed_mean": 9.0} for s in ("s1", "s5")}}


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.array([0.0, 0.9, 0.95, 1.0, 100.0])) == pytest.approx((0.9 + 0.95 + 1.0) / 3)
    assert iqm(np.arange(8.0)) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert iqm(np.array([0.7])) == pytest.approx(0.7)


def test_the_bootstrap_interval_holds_the_iqm_and_narrows_with_agreeing_seeds():
    spread = np.array([[0.5], [0.7], [0.9], [0.95], [1.0]])
    low, high = stratified_bootstrap(spread)
    assert low <= iqm(spread.ravel()) <= high and high - low > 0.1
    assert stratified_bootstrap(np.full((5, 2), 0.97)) == pytest.approx((0.97, 0.97))


def test_the_worst_seed_is_reported_for_every_metric_in_its_own_direction():
    reports = [_report(0.98, 0.01), _report(0.99, 0.0), _report(0.6, 0.3, 0.05)]
    study = summarise_seeds(reports, ["s1", "s5"])
    s1 = study["scenarios"]["s1"]
    assert s1["success"]["seeds"] == [0.98, 0.99, 0.6] and s1["success"]["worst"] == 0.6
    assert s1["collision"]["worst"] == 0.3  # the most collisions
    assert s1["steering_delta_mean"]["worst"] == 0.05
    assert s1["success"]["iqm"] == pytest.approx(np.mean([0.98, 0.99, 0.6]), abs=1e-4)  # none cut
    assert study["overall_success"]["worst_seed_mean"] == 0.6
    text = format_markdown("dagger", study, 200)
    assert "| s1 | 85.7" in text and "| 60.0 |" in text


def test_arl_seeds_trains_evaluates_and_tabulates_every_seed_and_resumes(tmp_path, capsys):
    from arl_planner.apps.cli import main

    model = tmp_path / "tiny.yaml"
    model.write_text("name: tiny\ndescription: a short DAgger run on the empty road\n"
                     "training: static\nrecipe: dagger\nsteps: 1\nscenario: straight\n"
                     "eval_episodes: 2\ntd3: {hidden: [32, 32]}\n"
                     "dagger: {rounds: 2, steps_per_round: 300, updates_per_round: 300}\n")
    args = ["seeds", "--model", str(model), "--seeds", "2", "--scenarios", "straight",
            "--episodes", "2", "--runs", str(tmp_path / "runs"), "--threads", "1"]
    assert main(args) == 0
    study = json.loads((tmp_path / "runs" / "results.json").read_text())
    assert study["seeds"] == 2 and len(study["scenarios"]["straight"]["success"]["seeds"]) == 2
    assert (tmp_path / "runs" / "eval" / "tiny-seed1.json").is_file()
    assert "| straight |" in (tmp_path / "runs" / "results.md").read_text()
    capsys.readouterr()
    assert main(args) == 0  # everything kept: nothing is trained or evaluated again
    assert "evaluate tiny-seed" not in capsys.readouterr().err
