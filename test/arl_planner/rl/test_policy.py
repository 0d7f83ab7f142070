"""Policies by name (the shipped ones) or by directory."""

from pathlib import Path

import pytest

from arl_planner.rl import policy
from arl_planner.rl.policy import DEFAULT_POLICY, resolve_policy


def test_names_resolve_to_the_shipped_policies_and_directories_to_themselves(tmp_path: Path):
    assert resolve_policy("default") == DEFAULT_POLICY
    assert resolve_policy("m4") == DEFAULT_POLICY  # the default is M4 of our recipe
    assert (DEFAULT_POLICY / "policy.json").is_file()
    assert resolve_policy(tmp_path) == tmp_path
    assert resolve_policy(str(tmp_path)) == tmp_path


def test_a_missing_policy_is_named(tmp_path: Path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="no checkpoint directory at"):
        resolve_policy(tmp_path / "nothing")
    monkeypatch.setattr(policy, "POLICIES", tmp_path)  # an install that ships none
    with pytest.raises(FileNotFoundError, match=r"policy 'm2' is not shipped in this install"):
        resolve_policy("m2")
