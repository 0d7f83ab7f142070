"""Reading safetensors files of float32 arrays: the one check of checkpoints and replay buffers.

A file must be readable, hold exactly the expected arrays, each of the expected shape, float32
and finite. Nothing is unpickled: safetensors holds raw arrays and a string-to-string header.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from safetensors import SafetensorError, safe_open


def read_header(file: Path, *, error: type[Exception] = ValueError
                ) -> tuple[dict[str, str], dict[str, tuple[int, ...]]]:
    """The metadata and the array shapes of a safetensors file, without reading the arrays.

    Raises:
        error: If the file is not a readable safetensors file.
    """
    try:
        with safe_open(str(file), framework="numpy") as handle:
            shapes = {key: tuple(handle.get_slice(key).get_shape())
                      for key in handle.keys()}  # noqa: SIM118 - a handle is not iterable
            return handle.metadata() or {}, shapes
    except (SafetensorError, OSError) as exc:
        raise error(f"{file} is not a readable safetensors file: {exc}") from exc


def read_arrays(file: Path, expected: Mapping[str, tuple[int, ...]], *,
                error: type[Exception] = ValueError) -> dict[str, np.ndarray]:
    """The arrays of a safetensors file that holds exactly ``expected`` (name -> shape).

    Raises:
        error: Naming the file and the array: unreadable, missing or unexpected arrays, a wrong
            shape or dtype (float32 is expected), or non-finite values.
    """
    try:
        with safe_open(str(file), framework="numpy") as handle:
            found = set(handle.keys())
            missing, unexpected = sorted(set(expected) - found), sorted(found - set(expected))
            if missing or unexpected:
                raise error(f"{file}: missing tensors {missing}, unexpected tensors "
                            f"{unexpected}")
            arrays = {}
            for key, shape in expected.items():
                part = handle.get_slice(key)
                if tuple(part.get_shape()) != tuple(shape):
                    raise error(f"{file}: tensor {key!r} has shape {tuple(part.get_shape())}, "
                                f"expected {tuple(shape)}")
                if part.get_dtype() != "F32":
                    raise error(f"{file}: tensor {key!r} has dtype {part.get_dtype()}, "
                                "expected F32 (float32)")
                arrays[key] = handle.get_tensor(key)
    except (SafetensorError, OSError) as exc:
        raise error(f"{file} is not a readable safetensors file: {exc}") from exc
    for key, array in arrays.items():
        bad = int(np.count_nonzero(~np.isfinite(array)))
        if bad:
            raise error(f"{file}: tensor {key!r} has {bad} non-finite values (NaN or inf)")
    return arrays
