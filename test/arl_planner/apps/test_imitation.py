"""`arl train` of a DAgger model: the student learns to drive from the expert, its checkpoint is
an ordinary policy, and a run cut after any round continues to the weights of an uncut run."""

import json

import numpy as np
import pytest
import torch

from arl_planner.apps import imitation
from arl_planner.apps.evaluation import make_driver, run_chunk
from arl_planner.apps.model_variants import load_model

TINY = """
name: tiny-dagger
description: a short DAgger run on the empty road
training: static
recipe: dagger
steps: 1
scenario: straight
eval_episodes: 2
td3: {hidden: [32, 32]}
dagger: {rounds: 3, steps_per_round: 300, updates_per_round: 300}
"""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return load_model(path)


def _actor_weights(run):
    from safetensors.torch import load_file

    return load_file(str(run / "last" / "actor.safetensors"))


def test_the_student_learns_to_drive_and_its_checkpoint_is_a_policy(tiny, tmp_path):
    summary = imitation.train_dagger(tiny, tmp_path / "run", threads=1)
    rows = (tmp_path / "run" / "rounds.csv").read_text().splitlines()
    assert len(rows) == 4 and rows[0].startswith("round,beta,dataset")
    assert summary["rounds"] == 3 and summary["last_validation_success"] == 1.0
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == summary
    assert not (tmp_path / "run" / imitation.RESUME_DIR).exists()
    driver = make_driver(tmp_path / "run" / "best")
    assert driver.info is not None and driver.info.metadata["recipe"] == "dagger"
    chunk = run_chunk(driver, "straight", 0, 3, seed=0)
    assert [r.outcome for r in chunk.records] == ["success"] * 3


def test_a_finished_run_returns_its_summary_and_another_model_is_refused(tiny, tmp_path):
    first = imitation.train_dagger(tiny, tmp_path / "run", threads=1)
    assert imitation.train_dagger(tiny, tmp_path / "run", threads=1) == first
    other = load_model(tmp_path / "tiny.yaml", {"dagger": {"rounds": 4}})
    with pytest.raises(ValueError, match="another model configuration"):
        imitation.train_dagger(other, tmp_path / "run", threads=1)


def test_a_run_cut_after_a_round_continues_to_the_uncut_weights(tiny, tmp_path, monkeypatch):
    imitation.train_dagger(tiny, tmp_path / "whole", threads=1)
    want = _actor_weights(tmp_path / "whole")

    real_fit, calls = imitation.fit, []

    def fit_then_die(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:  # the third round dies half-way, after its collection
            raise KeyboardInterrupt
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(imitation, "fit", fit_then_die)
    with pytest.raises(KeyboardInterrupt):
        imitation.train_dagger(tiny, tmp_path / "cut", threads=1)
    assert (tmp_path / "cut" / imitation.RESUME_DIR / "state.json").is_file()
    monkeypatch.setattr(imitation, "fit", real_fit)
    torch.manual_seed(123)  # the continued run must not depend on the caller's torch state
    np.random.seed(123)
    summary = imitation.train_dagger(tiny, tmp_path / "cut", threads=1)
    got = _actor_weights(tmp_path / "cut")
    assert summary["rounds"] == 3
    assert all(torch.equal(want[k], got[k]) for k in want)
    whole_rows = (tmp_path / "whole" / "rounds.csv").read_text().splitlines()
    cut_rows = (tmp_path / "cut" / "rounds.csv").read_text().splitlines()
    # Every column but the wall time is the uncut run's.
    assert [r.rsplit(",", 1)[0] for r in whole_rows] == [r.rsplit(",", 1)[0] for r in cut_rows]
