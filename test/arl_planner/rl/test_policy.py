"""Policies by name (the shipped ones) or by directory."""

from pathlib import Path

import pytest

from arl_planner.rl import policy
from arl_planner.rl.policy import DEFAULT_POLICY, resolve_policy


def test_names_resolve_to_the_shipped_policies_and_directories_to_themselves(tmp_path: Path):
    assert resolve_policy("default") == DEFAULT_POLICY
    assert resolve_policy("m4") == policy.POLICIES / "m4"
    assert (DEFAULT_POLICY / "policy.json").is_file()
    assert resolve_policy(tmp_path) == tmp_path
    assert resolve_policy(str(tmp_path)) == tmp_path


def test_a_missing_policy_is_named(tmp_path: Path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="no checkpoint directory at"):
        resolve_policy(tmp_path / "nothing")
    monkeypatch.setattr(policy, "POLICIES", tmp_path)  # an install that ships none
    with pytest.raises(FileNotFoundError, match=r"policy 'm2' is not shipped in this install"):
        resolve_policy("m2")


SHIPPED_HERE = [n for n in policy.SHIPPED if (policy.POLICIES / n).is_dir()]


@pytest.mark.parametrize("name", SHIPPED_HERE)
def test_each_shipped_policy_loads_to_train_with_its_evaluation_beside_it(name: str) -> None:
    import json

    from arl_planner.rl.checkpoint import load_trainable

    path = resolve_policy(name)
    agent, info = load_trainable(path)  # the contract's layout, every file and dimension
    assert agent.state_dim == info.state_dim and info.steps_trained > 0
    for mode in ("static", "adaptive"):
        report = path / f"eval_{mode}.json"
        if report.exists():  # an evaluation shipped beside it is of this mode, on S1-S5
            data = json.loads(report.read_text())
            assert data["adaptive"] is (mode == "adaptive")
            assert set(data["scenarios"]) == {"s1", "s2", "s3", "s4", "s5"}
    assert (path / "eval_static.json").exists() or (path / "eval_adaptive.json").exists()


def test_the_default_policy_is_shipped() -> None:
    assert "default" in SHIPPED_HERE
