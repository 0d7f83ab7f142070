"""TD3 checkpoints: a directory of safetensors files (the four networks, the Adam state) and
``policy.json`` (dimensions, hyper-parameters, the observation layout hash, counters and the
caller's metadata), written atomically and read back only when every part is consistent."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file
from torch import nn

from arl_planner.contract.config import is_kind as _is_kind
from arl_planner.contract.observation import ObservationLayout, default_layout
from arl_planner.rl.networks import Actor
from arl_planner.rl.networks import check_size as check_network_size
from arl_planner.rl.td3 import NETWORK_FILES, TD3, TD3Config
from arl_planner.rl.tensor_files import read_arrays

ACTION_DIM = 2
"""Every policy of the stack outputs ``[steering, throttle]``."""

CHECKPOINT_FORMAT_VERSION = 1
"""Version of the checkpoint directory layout written by `TD3.save`."""

POLICY_FILE = "policy.json"
OPTIM_FILE = "optim.safetensors"
_ADAM_TENSORS = ("exp_avg", "exp_avg_sq")
AGENT_FILES = (POLICY_FILE, *(f"{n}.safetensors" for n in NETWORK_FILES), OPTIM_FILE)
_REQUIRED_METADATA = {
    "observation_layout_hash": str, "train_avg_reward": float, "steps_trained": int,
}
_POLICY_FIELDS: dict[str, tuple[type, Callable[[Any], bool], str]] = {
    "state_dim": (int, lambda v: v > 0, "an int > 0"),
    "action_dim": (int, lambda v: v > 0, "an int > 0"),
    "max_action": (float, lambda v: math.isfinite(v) and v > 0, "a finite number > 0"),
    "observation_layout_hash": (str, lambda v: True, "a string"),
    "train_avg_reward": (float, math.isfinite, "a finite number"),
    "steps_trained": (int, lambda v: v >= 0, "an int >= 0"),
    "total_it": (int, lambda v: v >= 0, "an int >= 0"),
}
_POLICY_KEYS = ("format_version", "config", "optim_steps", "metadata", *_POLICY_FIELDS)

class CheckpointError(ValueError):
    """A checkpoint directory is missing a file or holds inconsistent or invalid contents (bad
    input, like any ValueError: the CLI says why without a traceback)."""


@dataclass(frozen=True)
class PolicyInfo:
    """What a checkpoint's policy.json says about the policy it holds."""

    config: TD3Config
    """Hyper-parameters the policy was trained with."""
    state_dim: int
    """Observation size."""
    action_dim: int
    """Action size."""
    max_action: float
    """Action bound."""
    observation_layout_hash: str
    """Hash of the observation layout the policy was trained on."""
    train_avg_reward: float
    """Average episode reward of the training phase (the adaptive module's threshold)."""
    steps_trained: int
    """Environment steps the policy was trained for."""
    total_it: int
    """Critic updates done so far (fixes the phase of the delayed actor updates)."""
    metadata: dict[str, Any]
    """Any further JSON-able metadata the caller stored."""


def save_agent(agent: TD3, directory: str | os.PathLike[str], *,
               metadata: Mapping[str, Any]) -> Path:
    """Write a checkpoint directory: the four networks, the Adam state and policy.json.

    Args:
        directory: created if missing; existing checkpoint files are replaced.
        metadata: must hold "observation_layout_hash" (str), "train_avg_reward" (float) and
            "steps_trained" (int); any other JSON-able keys are stored under "metadata".

    Returns:
        The checkpoint directory.

    Raises:
        ValueError: if a required metadata key is missing or has the wrong type, or the
            metadata is not JSON-able.
    """
    extras = dict(metadata)
    required: dict[str, Any] = {}
    for key, kind in _REQUIRED_METADATA.items():
        if key not in extras:
            raise ValueError(f"metadata is missing {key!r} ({kind.__name__})")
        value = extras.pop(key)
        if not _is_kind(value, kind):
            raise ValueError(f"metadata {key!r} must be a {kind.__name__}, got {value!r}")
        required[key] = kind(value)
    if not math.isfinite(required["train_avg_reward"]):
        raise ValueError(f"train_avg_reward must be finite, got {required['train_avg_reward']}")

    optim_tensors: dict[str, torch.Tensor] = {}
    optim_steps: dict[str, dict[str, int]] = {}
    for name in ("actor", "critic"):
        module, optimizer = getattr(agent, name), getattr(agent, f"{name}_optimizer")
        optim_steps[name] = {}
        for pname, param in module.named_parameters():
            state = optimizer.state.get(param)
            if not state:  # never stepped
                continue
            optim_steps[name][pname] = int(state["step"])
            for key in _ADAM_TENSORS:
                optim_tensors[f"{name}/{pname}/{key}"] = state[key]
    policy = {
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "config": asdict(agent.config),
        "state_dim": agent.state_dim,
        "action_dim": agent.action_dim,
        "max_action": agent.max_action,
        **required,
        "total_it": agent.total_it,
        "optim_steps": optim_steps,
        "metadata": extras,
    }
    # Serialise first, so metadata that is not JSON-able fails before any file is touched.
    try:
        text = json.dumps(policy, indent=2, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"metadata must be JSON-able without NaN/inf: {exc}") from exc

    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    for name in NETWORK_FILES:
        _atomic_save(getattr(agent, name).state_dict(), path / f"{name}.safetensors")
    _atomic_save(optim_tensors, path / OPTIM_FILE)
    # policy.json goes last: a directory with it has complete tensor files.
    tmp = path / f".{POLICY_FILE}.tmp"
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path / POLICY_FILE)
    return path



def load_agent(
    directory: str | os.PathLike[str], *, expected_layout_hash: str | None,
    device: str | None = None,
) -> tuple[TD3, PolicyInfo]:
    """Restore an agent (networks, targets, Adam state, update counter) to resume training.

    Args:
        directory: a checkpoint written by `save_agent`.
        expected_layout_hash: refuse a policy trained on another observation layout; None
            skips the check.
        device: device to load onto; None uses the checkpoint's configured device.

    Returns:
        The agent and the checkpoint's `PolicyInfo`.

    Raises:
        CheckpointError: naming the missing file, bad key, tensor or hash.
    """
    path = Path(directory)
    _require_files(path, AGENT_FILES)
    info, optim_steps = _read_policy(path, expected_layout_hash)
    return _build_agent(path, info, optim_steps, device), info


def _build_agent(path: Path, info: PolicyInfo, optim_steps: dict[str, dict[str, int]],
                 device: str | None) -> TD3:
    """The agent of a checked policy.json (sizes within the networks' limits), its tensors
    read and checked."""
    config = info.config
    if device is not None:
        config = replace(config, device=device)
    agent = TD3(info.state_dim, info.action_dim, info.max_action, config)
    for name in NETWORK_FILES:
        module: nn.Module = getattr(agent, name)
        expected = {k: v.shape for k, v in module.state_dict().items()}
        module.load_state_dict(_read_tensors(path / f"{name}.safetensors", expected))
    agent.total_it = info.total_it

    expected_optim: dict[str, torch.Size] = {}
    for name in ("actor", "critic"):
        params = dict(getattr(agent, name).named_parameters())
        steps = optim_steps.get(name, {})
        unknown = set(steps) - set(params)
        if unknown:
            raise CheckpointError(
                f"{path / POLICY_FILE}: optim_steps.{name} names unknown parameters "
                f"{sorted(unknown)}, expected a subset of {sorted(params)}"
            )
        for pname in steps:
            for key in _ADAM_TENSORS:
                expected_optim[f"{name}/{pname}/{key}"] = params[pname].shape
    optim_tensors = _read_tensors(path / OPTIM_FILE, expected_optim)
    for name in ("actor", "critic"):
        optimizer: torch.optim.Optimizer = getattr(agent, f"{name}_optimizer")
        state_dict = optimizer.state_dict()
        steps = optim_steps.get(name, {})
        state_dict["state"] = {
            index: {
                "step": torch.tensor(float(steps[pname])),
                **{key: optim_tensors[f"{name}/{pname}/{key}"] for key in _ADAM_TENSORS},
            }
            for index, (pname, _) in enumerate(getattr(agent, name).named_parameters())
            if pname in steps
        }
        optimizer.load_state_dict(state_dict)
    return agent




def load_actor_only(
    directory: str | os.PathLike[str], *, expected_layout_hash: str | None,
    device: str = "cpu",
) -> tuple[Actor, PolicyInfo]:
    """Load just the actor for inference (needs only actor.safetensors and policy.json).

    Args:
        directory: a checkpoint written by `TD3.save`.
        expected_layout_hash: refuse a policy trained on another observation layout; None
            skips the check.
        device: device to load the actor onto.

    Returns:
        The actor in eval mode (use `Actor.act` on numpy states) and the `PolicyInfo`.

    Raises:
        CheckpointError: naming the missing file, bad key, tensor or hash.
    """
    path = Path(directory)
    _require_files(path, [POLICY_FILE, "actor.safetensors"])
    info, _ = _read_policy(path, expected_layout_hash)
    return _build_actor(path, info, device), info


def _build_actor(path: Path, info: PolicyInfo, device: str) -> Actor:
    actor = Actor(info.state_dim, info.action_dim, info.max_action, info.config.hidden)
    expected = {k: v.shape for k, v in actor.state_dict().items()}
    actor.load_state_dict(_read_tensors(path / "actor.safetensors", expected))
    return actor.to(device).eval().requires_grad_(False)


def _check_dims(info: PolicyInfo, layout: ObservationLayout, path: Path) -> None:
    # A right hash with other sizes would load, then fail on the first state; checked before
    # any network is allocated.
    if (info.state_dim, info.action_dim) != (layout.size, ACTION_DIM):
        raise CheckpointError(
            f"checkpoint {path} maps {info.state_dim} observations to {info.action_dim} actions, "
            f"expected {layout.size} to {ACTION_DIM} (observation layout {layout.layout_hash})")


def load_policy(directory: str | os.PathLike[str], *, layout: ObservationLayout | None = None,
                device: str = "cpu") -> tuple[Actor, PolicyInfo]:
    """Load a policy to drive with: its actor, checked against the observation layout (the
    default one unless given): the layout hash and the dimensions, always, before any tensor
    is allocated or read.

    Raises:
        CheckpointError: naming the missing file, bad key, tensor, hash or dimension.
    """
    layout = layout or default_layout()
    path = Path(directory)
    _require_files(path, [POLICY_FILE, "actor.safetensors"])
    info, _ = _read_policy(path, layout.layout_hash)
    _check_dims(info, layout, path)
    return _build_actor(path, info, device), info


def load_trainable(directory: str | os.PathLike[str], *,
                   layout: ObservationLayout | None = None,
                   device: str | None = None) -> tuple[TD3, PolicyInfo]:
    """Load a policy to train further: the whole agent (networks, targets, Adam state, update
    counter), checked as :func:`load_policy` checks.

    Raises:
        CheckpointError: naming the missing file, bad key, tensor, hash or dimension.
    """
    layout = layout or default_layout()
    path = Path(directory)
    _require_files(path, AGENT_FILES)
    info, optim_steps = _read_policy(path, layout.layout_hash)
    _check_dims(info, layout, path)
    return _build_agent(path, info, optim_steps, device), info


def read_policy_info(
    directory: str | os.PathLike[str], *, expected_layout_hash: str | None
) -> PolicyInfo:
    """Read and validate a checkpoint's policy.json alone (no tensors).

    Raises:
        CheckpointError: naming the missing file, bad key or hash.
    """
    path = Path(directory)
    _require_files(path, [POLICY_FILE])
    return _read_policy(path, expected_layout_hash)[0]


def _atomic_save(tensors: Mapping[str, torch.Tensor], target: Path) -> None:
    tmp = target.with_name(f".{target.name}.tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, target)


def _require_files(path: Path, names: Iterable[str]) -> None:
    if not path.is_dir():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    missing = [name for name in names if not (path / name).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {path} is missing {', '.join(missing)}")


def _read_policy(
    path: Path, expected_layout_hash: str | None
) -> tuple[PolicyInfo, dict[str, dict[str, int]]]:
    file = path / POLICY_FILE
    try:
        raw = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{file} is not valid JSON: {exc}") from exc
    if not isinstance(raw, dict):
        raise CheckpointError(f"{file} must hold a JSON object, got {type(raw).__name__}")
    missing = [key for key in _POLICY_KEYS if key not in raw]
    if missing:
        raise CheckpointError(f"{file} is missing keys {missing}")
    if raw["format_version"] != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(
            f"{file}: format_version {raw['format_version']!r}, expected "
            f"{CHECKPOINT_FORMAT_VERSION}"
        )
    for key, (kind, ok, what) in _POLICY_FIELDS.items():
        if not _is_kind(raw[key], kind) or not ok(raw[key]):
            raise CheckpointError(f"{file}: {key!r} must be {what}, got {raw[key]!r}")
    for key in ("config", "optim_steps", "metadata"):
        if not isinstance(raw[key], dict):
            raise CheckpointError(f"{file}: {key!r} must be an object, got {raw[key]!r}")
    try:
        config = TD3Config.from_dict(raw["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{file}: invalid config: {exc}") from exc
    try:  # the sizes, before any loader allocates a network of them
        check_network_size(raw["state_dim"], raw["action_dim"], config.hidden)
        check_network_size(raw["state_dim"] + raw["action_dim"], 1, config.hidden, heads=2)
    except ValueError as exc:
        raise CheckpointError(f"{file}: {exc}") from exc
    optim_steps = raw["optim_steps"]
    for name, steps in optim_steps.items():
        if name not in ("actor", "critic") or not isinstance(steps, dict) or not all(
            isinstance(s, int) and s >= 0 for s in steps.values()
        ):
            raise CheckpointError(
                f"{file}: optim_steps[{name!r}] must map actor/critic parameter names to step "
                f"counts >= 0, got {steps!r}"
            )
    layout = raw["observation_layout_hash"]
    if expected_layout_hash is not None and layout != expected_layout_hash:
        raise CheckpointError(
            f"checkpoint {path} was trained on observation layout {layout!r}, but this node "
            f"uses layout {expected_layout_hash!r}"
        )
    info = PolicyInfo(
        config=config,
        state_dim=raw["state_dim"],
        action_dim=raw["action_dim"],
        max_action=float(raw["max_action"]),
        observation_layout_hash=layout,
        train_avg_reward=float(raw["train_avg_reward"]),
        steps_trained=raw["steps_trained"],
        total_it=raw["total_it"],
        metadata=raw["metadata"],
    )
    return info, optim_steps


def _read_tensors(file: Path, expected: Mapping[str, torch.Size]) -> dict[str, torch.Tensor]:
    arrays = read_arrays(file, {k: tuple(v) for k, v in expected.items()}, error=CheckpointError)
    return {k: torch.from_numpy(v) for k, v in arrays.items()}
