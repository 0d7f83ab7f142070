"""Unit tests of arl_planner.rl.replay_buffer: ring order, batch adds, sampling, files, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from arl_planner.rl.replay_buffer import ReplayBuffer


def transition(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]:
    """A transition whose every value encodes its index i."""
    return np.full(3, i), np.full(2, -i), np.full(3, i + 0.5), float(i), i % 2 == 1


def test_wrap_around_overwrites_the_oldest() -> None:
    buffer = ReplayBuffer(3, 2, capacity=5)
    for i in range(7):
        buffer.add(*transition(i))
    assert len(buffer) == 5 and buffer.ptr == 2
    # Rows 0 and 1 now hold transitions 5 and 6; 0 and 1 are gone.
    assert sorted(buffer.state[:, 0]) == [2, 3, 4, 5, 6]
    np.testing.assert_array_equal(buffer.state[:2, 0], [5, 6])
    np.testing.assert_array_equal(buffer.reward[:, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buffer.not_done[:, 0], [0, 1, 1, 0, 1])
    np.testing.assert_array_equal(buffer.action[:, 0], [-5, -6, -2, -3, -4])


def test_add_batch_matches_sequential_adds() -> None:
    one, many = ReplayBuffer(3, 2, capacity=5), ReplayBuffer(3, 2, capacity=5)
    rows = [transition(i) for i in range(12)]
    for row in rows:
        one.add(*row)
    columns = [np.array([row[k] for row in rows]) for k in range(5)]
    many.add(*transition(100))  # start mid-ring
    many.add_batch(*(c[:4] for c in columns))
    many.add_batch(*(c[4:] for c in columns))  # 8 rows into capacity 5: only the last 5 kept
    for name in ("state", "action", "next_state", "reward", "not_done"):
        got = np.roll(getattr(many, name), -many.ptr, axis=0)
        want = np.roll(getattr(one, name), -one.ptr, axis=0)
        np.testing.assert_array_equal(got, want, err_msg=name)
    assert len(many) == 5


def test_sample_returns_stored_rows_as_tensors() -> None:
    buffer = ReplayBuffer(3, 2, capacity=10)
    for i in range(4):
        buffer.add(*transition(i))
    state, action, next_state, reward, not_done = buffer.sample(64, np.random.default_rng(1))
    for t, width in ((state, 3), (action, 2), (next_state, 3), (reward, 1), (not_done, 1)):
        assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
        assert t.shape == (64, width)
    index = reward[:, 0].long()
    assert set(index.tolist()) <= {0, 1, 2, 3}  # never an unfilled row
    torch.testing.assert_close(state[:, 0], index.float())
    torch.testing.assert_close(action[:, 1], -index.float())
    torch.testing.assert_close(next_state[:, 2], index.float() + 0.5)
    torch.testing.assert_close(not_done[:, 0], 1.0 - (index % 2).float())
    again = buffer.sample(64, np.random.default_rng(1))
    assert torch.equal(again[0], state)


def test_sample_refuses_empty_buffer() -> None:
    with pytest.raises(ValueError, match="empty replay buffer"):
        ReplayBuffer(3, 2, capacity=4).sample(8)


def test_save_load_round_trip(tmp_path: Path) -> None:
    buffer = ReplayBuffer(3, 2, capacity=5)
    for i in range(7):
        buffer.add(*transition(i))
    path = tmp_path / "buffer.safetensors"
    buffer.save(path)
    loaded = ReplayBuffer.load(path)
    assert (loaded.capacity, loaded.ptr, len(loaded)) == (5, 2, 5)
    for name in ("state", "action", "next_state", "reward", "not_done"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(buffer, name))
    # Resumes writing where the original would have.
    loaded.add(*transition(7))
    assert loaded.state[2, 0] == 7


def test_save_load_partially_filled(tmp_path: Path) -> None:
    buffer = ReplayBuffer(3, 2, capacity=100)
    buffer.add(*transition(1))
    buffer.save(tmp_path / "b.safetensors")
    loaded = ReplayBuffer.load(tmp_path / "b.safetensors")
    assert (loaded.capacity, loaded.ptr, len(loaded)) == (100, 1, 1)
    assert loaded.state[0, 0] == 1


@pytest.mark.parametrize(
    ("index", "bad", "message"),
    [
        (0, np.zeros(4), r"state has shape \(4,\), expected \(3,\)"),
        (1, np.zeros((1, 2)), r"action has shape \(1, 2\), expected \(2,\)"),
        (2, np.array([0.0, np.nan, 0.0]), "next_state holds non-finite values"),
        (3, np.inf, "reward holds non-finite values"),
        (3, [1.0, 2.0], r"reward has shape \(2,\), expected \(1,\)"),
    ],
)
def test_add_refuses_bad_values(index: int, bad: object, message: str) -> None:
    buffer = ReplayBuffer(3, 2, capacity=5)
    row = list(transition(0))
    row[index] = bad
    with pytest.raises(ValueError, match=message):
        buffer.add(*row)
    assert len(buffer) == 0


def test_add_batch_refuses_bad_shapes() -> None:
    buffer = ReplayBuffer(3, 2, capacity=5)
    with pytest.raises(ValueError, match=r"actions has shape \(2, 3\), expected \(2, 2\)"):
        buffer.add_batch(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2),
                         np.zeros(2))
    with pytest.raises(ValueError, match="rewards holds non-finite values"):
        buffer.add_batch(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros((2, 3)),
                         np.array([0.0, np.nan]), np.zeros(2))
    assert len(buffer) == 0


def test_constructor_and_load_refusals(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="capacity must be a positive int, got 0"):
        ReplayBuffer(3, 2, capacity=0)
    with pytest.raises(ValueError, match="does not exist"):
        ReplayBuffer.load(tmp_path / "missing.safetensors")
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a safetensors file at all")
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        ReplayBuffer.load(corrupt)
