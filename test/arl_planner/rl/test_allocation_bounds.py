"""Sizes are checked before anything is allocated: network sizes from a checkpoint's
policy.json, replay-buffer capacities; and no file is ever unpickled."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file

from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import (
    CheckpointError,
    load_actor_only,
    load_agent,
    load_policy,
    load_trainable,
    read_policy_info,
    save_agent,
)
from arl_planner.rl.networks import MAX_PARAMETERS, Actor, Critic, check_size
from arl_planner.rl.replay_buffer import MAX_BYTES, ReplayBuffer, buffer_bytes
from arl_planner.rl.td3 import TD3, TD3Config


def _touch(path: str) -> None:
    Path(path).write_text("unpickled")


class Trap:
    """Pickled, it would write a file when unpickled: proof that nothing unpickles it."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (_touch, (str(self.marker),))


@pytest.fixture
def no_allocation(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail any test that builds a network layer or preallocates a buffer."""

    def refuse(*_args, **_kwargs):
        raise AssertionError("allocated before the sizes were checked")

    monkeypatch.setattr(torch.nn, "Linear", refuse)
    monkeypatch.setattr(torch, "empty", refuse)
    monkeypatch.setattr(np, "zeros", refuse)


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    agent = TD3(default_layout().size, 2, 1.0, TD3Config(hidden=(8,), batch_size=8))
    return save_agent(agent, tmp_path / "ckpt",
                      metadata={"observation_layout_hash": default_layout().layout_hash,
                                "train_avg_reward": 1.0, "steps_trained": 0})


LOADERS = {
    "load_policy": lambda p: load_policy(p),
    "load_trainable": lambda p: load_trainable(p),
    "load_actor_only": lambda p: load_actor_only(p, expected_layout_hash=None),
    "load_agent": lambda p: load_agent(p, expected_layout_hash=None),
    "read_policy_info": lambda p: read_policy_info(p, expected_layout_hash=None),
}


def _edit_policy(checkpoint: Path, **changes) -> None:
    path = checkpoint / "policy.json"
    policy = json.loads(path.read_text(encoding="utf-8"))
    for key, value in changes.items():
        if key == "hidden":
            policy["config"]["hidden"] = value
        else:
            policy[key] = value
    path.write_text(json.dumps(policy), encoding="utf-8")


@pytest.mark.parametrize("loader", LOADERS)
def test_a_gigantic_hidden_layer_is_refused_before_allocation(checkpoint: Path, loader: str,
                                                              no_allocation) -> None:
    _edit_policy(checkpoint, hidden=[10**9])
    with pytest.raises(CheckpointError, match=r"policy\.json: .*1000000000.*limit"):
        LOADERS[loader](checkpoint)


@pytest.mark.parametrize("loader", LOADERS)
def test_too_many_parameters_are_refused_naming_the_bytes(checkpoint: Path, loader: str,
                                                          no_allocation) -> None:
    _edit_policy(checkpoint, hidden=[8192] * 4)
    with pytest.raises(CheckpointError, match=r"hold \d+ parameters \(\d+ bytes of float32\), "
                                              rf"more than the limit of {MAX_PARAMETERS}"):
        LOADERS[loader](checkpoint)


def test_other_dimensions_with_the_right_hash_are_refused_before_allocation(
        checkpoint: Path, no_allocation) -> None:
    _edit_policy(checkpoint, state_dim=10**9)
    for load in (load_policy, load_trainable):
        with pytest.raises(CheckpointError, match="wider than the limit"):
            load(checkpoint)
    _edit_policy(checkpoint, state_dim=58)
    for load in (load_policy, load_trainable):  # within limits, but not this layout's
        with pytest.raises(CheckpointError, match="maps 58 observations to 2 actions"):
            load(checkpoint)


def _pickled(obj: object) -> bytes:
    """``obj`` as a plain pickle stream (torch's legacy, non-zip format), written only."""
    out = io.BytesIO()
    torch.save(obj, out, _use_new_zipfile_serialization=False)
    return out.getvalue()


@pytest.mark.parametrize("name", ["actor.safetensors", "critic.safetensors",
                                  "optim.safetensors"])
def test_a_pickle_renamed_safetensors_is_refused_and_never_unpickled(
        checkpoint: Path, tmp_path: Path, name: str) -> None:
    marker = tmp_path / "unpickled"
    (checkpoint / name).write_bytes(_pickled({"weight": Trap(marker)}))
    with pytest.raises(CheckpointError, match=rf"{name} is not a readable safetensors file"):
        load_trainable(checkpoint)
    torch.save({"weight": Trap(marker)}, checkpoint / name)  # torch's zip of a pickle
    with pytest.raises(CheckpointError, match=rf"{name} is not a readable safetensors file"):
        load_trainable(checkpoint)
    if name == "actor.safetensors":
        with pytest.raises(CheckpointError, match="is not a readable safetensors file"):
            load_policy(checkpoint)
    assert not marker.exists()


def test_a_pickle_renamed_buffer_is_refused_and_never_unpickled(tmp_path: Path) -> None:
    marker, file = tmp_path / "unpickled", tmp_path / "buffer.safetensors"
    file.write_bytes(_pickled(Trap(marker)))
    with pytest.raises(ValueError, match="is not a readable safetensors file"):
        ReplayBuffer.load(file)
    assert not marker.exists()


def test_network_limits() -> None:
    actor, critic = Actor(59, 2, 1.0, (400, 300)), Critic(59, 2, (400, 300))
    assert check_size(59, 2, (400, 300)) == sum(p.numel() for p in actor.parameters())
    assert check_size(61, 1, (400, 300), heads=2) == sum(p.numel() for p in critic.parameters())
    for sizes, message in ((((8,) * 9), "has 9 layers, more than the limit of 8"),
                           ((0,), "must be positive ints"), ((True,), "must be positive ints")):
        with pytest.raises(ValueError, match=message):
            check_size(59, 2, sizes)


def test_networks_refuse_before_allocating(no_allocation) -> None:
    with pytest.raises(ValueError, match="wider than the limit of 8192"):
        Actor(59, 2, 1.0, (10**9,))
    with pytest.raises(ValueError, match="more than the limit"):
        Critic(59, 2, (8000, 8000))


def test_buffer_capacity_is_bounded_before_allocation(no_allocation) -> None:
    expected = buffer_bytes(59, 2, 10**7)
    assert expected == 4_880_000_000  # the 4.9 GB
    with pytest.raises(ValueError, match=rf"capacity 10000000 .* would take {expected} bytes "
                                         rf"\(4.54 GiB\), more than the limit of {MAX_BYTES} "
                                         r"bytes \(2.00 GiB, capacity 4400581 at these sizes\)"):
        ReplayBuffer(59, 2, 10**7)
    with pytest.raises(ValueError, match="more than the limit of 1000 bytes"):
        ReplayBuffer(3, 2, 100, max_bytes=1000)


def test_a_buffer_file_claiming_a_huge_capacity_is_refused_before_allocation(
        tmp_path: Path) -> None:
    file = tmp_path / "buffer.safetensors"
    arrays = {name: np.zeros((0, width), np.float32) for name, width in
              (("state", 59), ("action", 2), ("next_state", 59), ("reward", 1),
               ("not_done", 1))}
    save_file(arrays, str(file), metadata={"format": "arl_planner.ReplayBuffer/1",
                                           "capacity": str(10**9), "ptr": "0", "size": "0"})
    with pytest.raises(ValueError, match=r"capacity 1000000000 .* more than the limit"):
        ReplayBuffer.load(file)
    save_file({**arrays, "state": np.zeros(3, np.float32)}, str(file), metadata={
        "format": "arl_planner.ReplayBuffer/1", "capacity": "5", "ptr": "0", "size": "0"})
    with pytest.raises(ValueError, match=r"arrays \['state'\] have shapes \[\(3,\)\]"):
        ReplayBuffer.load(file)
