"""``arl train --from-bag``: every recorded transition fills the buffer, the updates run, and the
checkpoint written loads and says where it came from."""

from __future__ import annotations

from pathlib import Path

import pytest

from arl_planner.apps.offline_recording import record_offline
from arl_planner.apps.offline_training import train_from_bags
from arl_planner.bag.bag import BagError
from arl_planner.rl.checkpoint import load_trainable
from arl_planner.rl.policy import resolve_policy


def test_training_from_a_bag_uses_every_transition_and_saves_a_loadable_policy(
        tmp_path: Path) -> None:
    bag = tmp_path / "run"
    records = record_offline(bag, 1, scenario="straight", seed=3)
    summary = train_from_bags([bag], resolve_policy("default"), tmp_path / "out", updates=20)
    assert summary["transitions"] == sum(r.steps for r in records)
    assert summary["updates"] == 20 and summary["critic_loss_last"] >= 0.0
    _, info = load_trainable(tmp_path / "out")
    assert info.metadata["offline"]["transitions"] == summary["transitions"]
    with pytest.raises(ValueError, match="updates=0"):
        train_from_bags([bag], resolve_policy("default"), tmp_path / "x", updates=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError):
        train_from_bags([tmp_path / "empty"], resolve_policy("default"), tmp_path / "y",
                        updates=1)
