"""The one reader of checkpoints' and buffers' arrays refuses every bad file by name."""

from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file
from safetensors.torch import save_file as save_torch

from arl_planner.rl.tensor_files import read_arrays, read_header

GOOD = {"a": np.zeros((2, 3), np.float32), "b": np.ones(4, np.float32)}
SHAPES = {"a": (2, 3), "b": (4,)}


def _file(tmp_path: Path, arrays: dict, metadata: dict | None = None) -> Path:
    path = tmp_path / "t.safetensors"
    save_file(arrays, str(path), metadata=metadata)
    return path


def test_a_good_file_reads_back(tmp_path: Path) -> None:
    path = _file(tmp_path, GOOD, {"format": "x"})
    arrays = read_arrays(path, SHAPES)
    assert all(np.array_equal(arrays[k], GOOD[k]) for k in GOOD)
    assert read_header(path) == ({"format": "x"}, SHAPES)


@pytest.mark.parametrize(("arrays", "message"), [
    ({"a": GOOD["a"]}, r"missing tensors \['b'\], unexpected tensors \[\]"),
    ({**GOOD, "c": GOOD["b"]}, r"missing tensors \[\], unexpected tensors \['c'\]"),
    ({**GOOD, "a": np.zeros((3, 2), np.float32)}, r"tensor 'a' has shape \(3, 2\), expected "
                                                  r"\(2, 3\)"),
    ({**GOOD, "b": np.ones(4, np.float64)}, r"tensor 'b' has dtype F64, expected F32"),
    ({**GOOD, "b": np.array([1, np.nan, np.inf, 0], np.float32)},
     r"tensor 'b' has 2 non-finite values"),
])
def test_bad_arrays_are_named(tmp_path: Path, arrays: dict, message: str) -> None:
    with pytest.raises(KeyError, match=message):
        read_arrays(_file(tmp_path, arrays), SHAPES, error=KeyError)


def test_bf16_and_garbage_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "bf16.safetensors"
    save_torch({"a": torch.zeros(2, 3, dtype=torch.bfloat16), "b": torch.ones(4)}, str(path))
    with pytest.raises(ValueError, match=r"tensor 'a' has dtype BF16, expected F32"):
        read_arrays(path, SHAPES)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\xff" * 64)
    for read in (lambda: read_arrays(junk, SHAPES), lambda: read_header(junk)):
        with pytest.raises(ValueError, match="is not a readable safetensors file"):
            read()
