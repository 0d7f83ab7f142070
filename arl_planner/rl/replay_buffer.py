"""Fixed-capacity replay buffer of (state, action, next_state, reward, not_done) transitions:
preallocated float32 ring arrays, uniform sampling into torch tensors, safetensors files."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import save_file

from arl_planner.rl.tensor_files import read_arrays, read_header

_FORMAT = "arl_planner.ReplayBuffer/1"
_ARRAYS = ("state", "action", "next_state", "reward", "not_done")
MAX_BYTES = 2 * 2**30
"""The most memory [bytes] a buffer may preallocate: 2 GiB, some 4.4 M transitions of the
59-value observation (the paper's 1 M take 488 MB). A larger capacity is refused before any
array is allocated."""


def buffer_bytes(state_dim: int, action_dim: int, capacity: int) -> int:
    """The bytes of float32 arrays a buffer of ``capacity`` transitions preallocates."""
    return 4 * capacity * (2 * state_dim + action_dim + 2)


class ReplayBuffer:
    """Ring buffer of transitions; once full, each add overwrites the oldest transition.

    Args:
        state_dim: observation size.
        action_dim: action size.
        capacity: maximum number of transitions kept.
        seed: seed of the buffer's own sampling generator (used when `sample` gets no rng).
        max_bytes: the most memory the arrays may take.

    Raises:
        ValueError: For a size that is not a positive int, or a capacity whose arrays would
            take more than ``max_bytes`` (naming the capacity, the bytes and the limit), before
            anything is allocated.
    """

    def __init__(
        self, state_dim: int, action_dim: int, capacity: int, *, seed: int | None = None,
        max_bytes: int = MAX_BYTES,
    ) -> None:
        for name, value in (("state_dim", state_dim), ("action_dim", action_dim),
                            ("capacity", capacity)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        size = buffer_bytes(state_dim, action_dim, capacity)
        if size > max_bytes:
            most = max_bytes // buffer_bytes(state_dim, action_dim, 1)
            raise ValueError(
                f"replay buffer capacity {capacity} of {state_dim}-value states and "
                f"{action_dim}-value actions would take {size} bytes ({size / 2**30:.2f} GiB), "
                f"more than the limit of {max_bytes} bytes ({max_bytes / 2**30:.2f} GiB, "
                f"capacity {most} at these sizes)")
        self.state_dim = state_dim
        self.action_dim = action_dim
        self.capacity = capacity
        self.state = np.zeros((capacity, state_dim), dtype=np.float32)
        self.action = np.zeros((capacity, action_dim), dtype=np.float32)
        self.next_state = np.zeros((capacity, state_dim), dtype=np.float32)
        self.reward = np.zeros((capacity, 1), dtype=np.float32)
        self.not_done = np.zeros((capacity, 1), dtype=np.float32)
        self.ptr = 0
        """Row the next transition is written to."""
        self.size = 0
        """Number of valid rows."""
        self.rng = np.random.default_rng(seed)
        """The buffer's own sampling generator (its state is part of a resumable run)."""

    def __len__(self) -> int:
        """Number of transitions held (at most `capacity`)."""
        return self.size

    def _rows(self, name: str, value: object, width: int, n: int | None) -> np.ndarray:
        array = np.asarray(value, dtype=np.float32)
        expected = (width,) if n is None else (n, width)
        if width == 1 and array.shape == expected[:-1]:
            array = array.reshape(expected)
        if array.shape != expected:
            raise ValueError(f"{name} has shape {array.shape}, expected {expected}")
        if not np.isfinite(array).all():
            raise ValueError(f"{name} holds non-finite values (NaN or inf): {array}")
        return array

    def add(
        self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray, reward: float,
        done: bool | float,
    ) -> None:
        """Store one transition in O(1).

        Args:
            state: (state_dim,) observation before the action.
            action: (action_dim,) action taken.
            next_state: (state_dim,) observation after the action.
            reward: scalar reward.
            done: whether the episode terminated (not truncated) at next_state, so the TD
                target does not bootstrap from it.

        Raises:
            ValueError: naming the value with the wrong shape or a non-finite entry.
        """
        i = self.ptr
        self.state[i] = self._rows("state", state, self.state_dim, None)
        self.action[i] = self._rows("action", action, self.action_dim, None)
        self.next_state[i] = self._rows("next_state", next_state, self.state_dim, None)
        self.reward[i] = self._rows("reward", reward, 1, None)
        self.not_done[i] = 1.0 - self._rows("done", done, 1, None)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def add_batch(
        self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray,
        rewards: np.ndarray, dones: np.ndarray,
    ) -> None:
        """Store n transitions at once, in order (as n calls of `add` would).

        Args:
            states: (n, state_dim).
            actions: (n, action_dim).
            next_states: (n, state_dim).
            rewards: (n,) or (n, 1).
            dones: (n,) or (n, 1), 1 where the episode terminated.

        Raises:
            ValueError: naming the value with the wrong shape or a non-finite entry.
        """
        states = np.asarray(states)
        n = states.shape[0] if states.ndim else 0
        arrays = (
            self._rows("states", states, self.state_dim, n),
            self._rows("actions", actions, self.action_dim, n),
            self._rows("next_states", next_states, self.state_dim, n),
            self._rows("rewards", rewards, 1, n),
            1.0 - self._rows("dones", dones, 1, n),
        )
        if n == 0:
            return
        # Only the last `capacity` rows survive a batch larger than the buffer.
        keep = min(n, self.capacity)
        index = (self.ptr + (n - keep) + np.arange(keep)) % self.capacity
        for name, array in zip(_ARRAYS, arrays, strict=True):
            getattr(self, name)[index] = array[n - keep:]
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(
        self, batch_size: int, rng: np.random.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Draw `batch_size` transitions uniformly with replacement.

        Args:
            batch_size: number of rows.
            rng: generator to draw indices from; the buffer's own one when None.

        Returns:
            (state, action, next_state, reward, not_done) float32 CPU tensors, each
            (batch_size, width); reward and not_done have width 1.

        Raises:
            ValueError: if the buffer is empty or batch_size is not positive.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        index = (rng or self.rng).integers(0, self.size, size=batch_size)
        # np.take into fresh arrays, then zero-copy torch views of them.
        return (
            torch.from_numpy(np.take(self.state, index, axis=0)),
            torch.from_numpy(np.take(self.action, index, axis=0)),
            torch.from_numpy(np.take(self.next_state, index, axis=0)),
            torch.from_numpy(np.take(self.reward, index, axis=0)),
            torch.from_numpy(np.take(self.not_done, index, axis=0)),
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the filled rows and the ring position to one .safetensors file.

        Args:
            path: target file; replaced atomically if it exists.
        """
        target = Path(path)
        tensors = {name: np.ascontiguousarray(getattr(self, name)[:self.size])
                   for name in _ARRAYS}
        metadata = {"format": _FORMAT, "capacity": str(self.capacity), "ptr": str(self.ptr),
                    "size": str(self.size)}
        tmp = target.with_name(f".{target.name}.tmp")
        save_file(tensors, str(tmp), metadata=metadata)
        os.replace(tmp, target)

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, seed: int | None = None) -> ReplayBuffer:
        """Read a buffer written by `save`.

        Args:
            path: the .safetensors file.
            seed: seed of the loaded buffer's sampling generator.

        Raises:
            ValueError: if the file is missing, unreadable, of another format, or its arrays
                have inconsistent shapes or non-finite values.
        """
        file = Path(path)
        if not file.is_file():
            raise ValueError(f"replay buffer file {file} does not exist")
        metadata, shapes = read_header(file)
        if metadata.get("format") != _FORMAT:
            raise ValueError(
                f"{file}: format {metadata.get('format')!r}, expected {_FORMAT!r}"
            )
        try:
            capacity, ptr, size = (int(metadata[k]) for k in ("capacity", "ptr", "size"))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{file}: bad capacity/ptr/size metadata {metadata}") from exc
        missing = [name for name in _ARRAYS if name not in shapes]
        if missing:
            raise ValueError(f"{file} is missing arrays {missing}")
        flat = [name for name in ("state", "action") if len(shapes[name]) != 2]
        if flat:
            raise ValueError(f"{file}: arrays {flat} have shapes {[shapes[n] for n in flat]}, "
                             "expected (rows, width)")
        state_dim, action_dim = shapes["state"][-1], shapes["action"][-1]
        # Until the ring is full, rows fill from 0 and ptr == size. Checked, and the capacity
        # bounded (the constructor), before anything is allocated.
        if not (0 <= ptr < capacity and (size == capacity or ptr == size)):
            raise ValueError(f"{file}: ptr {ptr} / size {size} do not fit capacity {capacity}")
        buffer = cls(state_dim, action_dim, capacity, seed=seed)
        widths = {"state": state_dim, "action": action_dim, "next_state": state_dim,
                  "reward": 1, "not_done": 1}
        arrays = read_arrays(file, {name: (size, width) for name, width in widths.items()})
        for name, array in arrays.items():
            getattr(buffer, name)[:size] = array
        buffer.ptr, buffer.size = ptr, size
        return buffer
