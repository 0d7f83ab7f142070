"""Checkpoint tests: a save/load round trip resumes training exactly, and every kind of broken
checkpoint is refused with a CheckpointError that names the problem."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from arl_planner.rl.checkpoint import CheckpointError, load_actor_only, load_agent, save_agent
from arl_planner.rl.td3 import TD3, TD3Config

STATE_DIM, ACTION_DIM = 5, 2
LAYOUT = "0123456789abcdef"
METADATA = {"observation_layout_hash": LAYOUT, "train_avg_reward": 12.5, "steps_trained": 3000,
            "git_revision": "abc1234"}


class FixedBatch:
    """A stand-in replay buffer with one fixed mini-batch."""

    def __init__(self) -> None:
        g = torch.Generator().manual_seed(0)
        self.batch = (torch.rand(8, STATE_DIM, generator=g),
                      torch.rand(8, ACTION_DIM, generator=g) * 2 - 1,
                      torch.rand(8, STATE_DIM, generator=g), torch.randn(8, 1, generator=g),
                      torch.ones(8, 1))

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        return tuple(t.clone() for t in self.batch)


def trained_agent() -> TD3:
    torch.manual_seed(0)
    agent = TD3(STATE_DIM, ACTION_DIM, 1.0, TD3Config(hidden=(16, 8), batch_size=8))
    agent.train(FixedBatch(), iterations=3)  # odd: the resumed run must keep the actor's phase
    return agent


@pytest.fixture
def checkpoint(tmp_path: Path) -> Path:
    return save_agent(trained_agent(), tmp_path / "ckpt", metadata=METADATA)


def all_parameters(agent: TD3) -> list[torch.Tensor]:
    return [p.detach().clone() for name in ("actor", "critic", "actor_target", "critic_target")
            for p in getattr(agent, name).parameters()]


def test_round_trip_restores_actions_and_resumes_training(tmp_path: Path) -> None:
    agent = trained_agent()
    path = save_agent(agent, tmp_path / "ckpt", metadata=METADATA)
    assert sorted(p.name for p in path.iterdir()) == [
        "actor.safetensors", "actor_target.safetensors", "critic.safetensors",
        "critic_target.safetensors", "optim.safetensors", "policy.json"]
    loaded, info = load_agent(path, expected_layout_hash=LAYOUT)
    assert (info.observation_layout_hash, info.train_avg_reward, info.steps_trained) == (
        LAYOUT, 12.5, 3000)
    assert info.metadata == {"git_revision": "abc1234"}
    assert info.config == agent.config and info.total_it == 3

    states = np.random.default_rng(0).random((10, STATE_DIM))
    np.testing.assert_array_equal(loaded.select_action(states), agent.select_action(states))

    # Identical continued training proves Adam moments, step counts and total_it came back.
    for a in (agent, loaded):
        torch.manual_seed(7)
        a.train(FixedBatch(), iterations=3)
    for p, q in zip(all_parameters(agent), all_parameters(loaded), strict=True):
        assert torch.equal(p, q)


def test_resume_differs_without_optimiser_state(checkpoint: Path) -> None:
    # Guards the test above: a fresh Adam on the same weights would train differently.
    reference, _ = load_agent(checkpoint, expected_layout_hash=None)
    fresh, _ = load_agent(checkpoint, expected_layout_hash=None)
    fresh.critic_optimizer.state.clear()
    for a in (reference, fresh):
        torch.manual_seed(7)
        a.train(FixedBatch(), iterations=1)
    assert not torch.equal(reference.critic.weights[0], fresh.critic.weights[0])


def test_load_actor_only_needs_actor_and_policy(checkpoint: Path, tmp_path: Path) -> None:
    slim = tmp_path / "slim"
    slim.mkdir()
    for name in ("actor.safetensors", "policy.json"):
        (slim / name).write_bytes((checkpoint / name).read_bytes())
    actor, info = load_actor_only(slim, expected_layout_hash=LAYOUT)
    full, _ = load_agent(checkpoint, expected_layout_hash=LAYOUT)
    state = np.linspace(0, 1, STATE_DIM)
    np.testing.assert_array_equal(actor.act(state), full.select_action(state))
    assert info.state_dim == STATE_DIM and not actor.training
    with pytest.raises(CheckpointError, match=r"is missing critic\.safetensors"):
        load_agent(slim, expected_layout_hash=LAYOUT)


@pytest.mark.parametrize("name", ["actor.safetensors", "critic_target.safetensors",
                                  "optim.safetensors", "policy.json"])
def test_missing_file_is_named(checkpoint: Path, name: str) -> None:
    (checkpoint / name).unlink()
    with pytest.raises(CheckpointError, match=f"is missing {name}"):
        load_agent(checkpoint, expected_layout_hash=LAYOUT)


def test_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_actor_only(tmp_path / "nowhere", expected_layout_hash=None)


def test_shape_mismatch_names_tensor_and_shapes(checkpoint: Path) -> None:
    tensors = load_file(checkpoint / "critic.safetensors")
    tensors["weights.1"] = torch.zeros(2, 16, 9)
    save_file(tensors, checkpoint / "critic.safetensors")
    with pytest.raises(CheckpointError,
                       match=r"tensor 'weights.1' has shape \(2, 16, 9\), expected \(2, 16, 8\)"):
        load_agent(checkpoint, expected_layout_hash=LAYOUT)


def test_missing_and_unexpected_tensors_are_named(checkpoint: Path) -> None:
    tensors = load_file(checkpoint / "actor.safetensors")
    tensors["extra"] = tensors.pop("layers.0.bias")
    save_file(tensors, checkpoint / "actor.safetensors")
    message = r"missing tensors \['layers.0.bias'\], unexpected tensors \['extra'\]"
    with pytest.raises(CheckpointError, match=message):
        load_actor_only(checkpoint, expected_layout_hash=None)


def test_layout_hash_mismatch_shows_both(checkpoint: Path) -> None:
    with pytest.raises(CheckpointError,
                       match=f"trained on observation layout '{LAYOUT}', but this node uses "
                             "layout 'ffffffffffffffff'"):
        load_actor_only(checkpoint, expected_layout_hash="ffffffffffffffff")


@pytest.mark.parametrize("file", ["actor_target.safetensors", "optim.safetensors"])
def test_non_finite_weight_is_named(checkpoint: Path, file: str) -> None:
    tensors = load_file(checkpoint / file)
    key = sorted(tensors)[0]
    tensors[key].view(-1)[0] = float("nan")
    save_file(tensors, checkpoint / file)
    with pytest.raises(CheckpointError, match=f"tensor '{key}' has 1 non-finite values"):
        load_agent(checkpoint, expected_layout_hash=LAYOUT)


def test_corrupt_json(checkpoint: Path) -> None:
    (checkpoint / "policy.json").write_text('{"config": {', encoding="utf-8")
    with pytest.raises(CheckpointError, match=r"policy\.json is not valid JSON"):
        load_actor_only(checkpoint, expected_layout_hash=None)


def test_corrupt_tensor_file(checkpoint: Path) -> None:
    (checkpoint / "critic.safetensors").write_bytes(b"\x00" * 5)
    with pytest.raises(CheckpointError, match=r"critic\.safetensors is not a readable"):
        load_agent(checkpoint, expected_layout_hash=LAYOUT)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p.pop("train_avg_reward"), r"missing keys \['train_avg_reward'\]"),
        (lambda p: p.update(state_dim=0), "'state_dim' must be an int > 0, got 0"),
        (lambda p: p.update(steps_trained="many"), "'steps_trained' must be an int >= 0"),
        (lambda p: p["config"].update(tau=2.0), r"invalid config: .*tau: got 2.0, expected <= 1"),
        (lambda p: p["config"].update(hiden=[4]), r"invalid config: .*unknown field\(s\) \['hiden"),
        (lambda p: p.update(format_version=99), "format_version 99, expected 1"),
        (lambda p: p["optim_steps"]["critic"].update(bogus=1), "names unknown parameters"),
    ],
)
def test_malformed_policy_json(checkpoint: Path, edit, message: str) -> None:
    path = checkpoint / "policy.json"
    policy = json.loads(path.read_text(encoding="utf-8"))
    edit(policy)
    path.write_text(json.dumps(policy), encoding="utf-8")
    with pytest.raises(CheckpointError, match=message):
        load_agent(checkpoint, expected_layout_hash=LAYOUT)


def test_save_requires_the_contract_metadata(tmp_path: Path) -> None:
    agent = trained_agent()
    with pytest.raises(ValueError, match="metadata is missing 'steps_trained'"):
        save_agent(agent, tmp_path,
                   metadata={"observation_layout_hash": LAYOUT, "train_avg_reward": 1.0})
    with pytest.raises(ValueError, match="'train_avg_reward' must be a float, got 'high'"):
        save_agent(agent, tmp_path, metadata={**METADATA, "train_avg_reward": "high"})
    with pytest.raises(ValueError, match="metadata must be JSON-able"):
        save_agent(agent, tmp_path / "x", metadata={**METADATA, "when": object()})
    assert not (tmp_path / "x").exists()


def test_untrained_agent_round_trips(tmp_path: Path) -> None:
    agent = TD3(STATE_DIM, ACTION_DIM, 2.0, TD3Config(hidden=(4,), batch_size=8))
    path = save_agent(agent, tmp_path / "fresh", metadata=METADATA)
    loaded, info = load_agent(path, expected_layout_hash=LAYOUT, device="cpu")
    assert info.total_it == 0 and loaded.max_action == 2.0
    assert loaded.train(FixedBatch(), iterations=2)["actor_updates"] == 1


def test_a_checkpoint_written_before_precision_still_loads_and_trains(tmp_path: Path) -> None:
    # Written before TD3Config.precision replaced bf16_autocast: read as the fp32 update.
    fp32 = TD3(59, 2, 1.0, TD3Config(hidden=(16, 16), batch_size=256, precision="fp32"))
    path = save_agent(fp32, tmp_path / "old", metadata=METADATA | {"observation_layout_hash": "x"})
    policy = json.loads((path / "policy.json").read_text())
    del policy["config"]["precision"]
    policy["config"]["bf16_autocast"] = False
    (path / "policy.json").write_text(json.dumps(policy))
    agent, info = load_agent(path, expected_layout_hash=None)
    assert info.config.precision == "fp32" and info.config.hidden == (16, 16)
    g = torch.Generator().manual_seed(0)
    batch = (torch.rand(256, 59, generator=g), torch.rand(256, 2, generator=g) * 2 - 1,
             torch.rand(256, 59, generator=g), torch.randn(256, 1, generator=g),
             torch.ones(256, 1))

    class Sampler:
        def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
            return batch

    stats = agent.train(Sampler(), iterations=2)
    assert np.isfinite(stats["critic_loss"]) and stats["actor_updates"] == 1
    actor, _ = load_actor_only(path, expected_layout_hash=None)
    assert actor.act(np.zeros(59)).shape == (2,)


def test_load_policy_checks_layout_and_dimensions_always(tmp_path: Path) -> None:
    from arl_planner.contract.observation import default_layout
    from arl_planner.rl.checkpoint import load_policy, load_trainable

    layout = default_layout()
    # The right hash, other sizes: it would load, then fail on the first frame.
    save_agent(TD3(58, 2, 1.0, TD3Config(hidden=(8, 8))), tmp_path / "narrow", metadata={
        "observation_layout_hash": layout.layout_hash, "train_avg_reward": 0.0,
        "steps_trained": 0})
    for load in (load_policy, load_trainable):
        with pytest.raises(CheckpointError, match="maps 58 observations to 2 actions, expected 59"):
            load(tmp_path / "narrow")
    save_agent(TD3(59, 2, 1.0, TD3Config(hidden=(8, 8))), tmp_path / "other", metadata={
        "observation_layout_hash": "not-this-one", "train_avg_reward": 0.0, "steps_trained": 0})
    with pytest.raises(CheckpointError, match="trained on observation layout 'not-this-one'"):
        load_policy(tmp_path / "other")
    shipped = Path(__file__).resolve().parents[3] / "arl_planner" / "policies" / "default"
    actor, info = load_policy(shipped)
    assert info.state_dim == layout.size and actor.act(np.zeros(layout.size)).shape == (2,)
