"""TD3 (Fujimoto et al., 2018) as the paper's authors ran it: actor, fused twin critic, agent, and
safetensors checkpoints that refuse to load anything inconsistent."""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, dataclass, fields, replace
from numbers import Integral, Real
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

CHECKPOINT_FORMAT_VERSION = 1
"""Version of the checkpoint directory layout written by `TD3.save`."""

POLICY_FILE = "policy.json"
NETWORK_FILES = ("actor", "critic", "actor_target", "critic_target")
OPTIM_FILE = "optim.safetensors"
_ADAM_TENSORS = ("exp_avg", "exp_avg_sq")
_BATCH_NAMES = ("state", "action", "next_state", "reward", "not_done")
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
_CONFIG_RANGES: dict[str, tuple[Callable[[float], bool], str]] = {
    "lr": (lambda v: v > 0, "> 0"),
    "discount": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "tau": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "policy_noise": (lambda v: v >= 0, ">= 0"),
    "noise_clip": (lambda v: v >= 0, ">= 0"),
    "expl_noise": (lambda v: v >= 0, ">= 0"),
}
_POLICY_KEYS = ("format_version", "config", "optim_steps", "metadata", *_POLICY_FIELDS)


class CheckpointError(Exception):
    """A checkpoint directory is missing a file or holds inconsistent or invalid contents."""


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters; the defaults are the values the paper's authors ran."""

    hidden: tuple[int, ...] = (400, 300)
    """Hidden layer widths of the actor and of each critic head (ReLU between layers)."""
    lr: float = 1e-3
    """Adam learning rate for actor and critic (Adam's other settings are torch's defaults)."""
    discount: float = 0.99
    """Discount factor gamma of the TD target."""
    tau: float = 0.005
    """Polyak factor: target <- (1 - tau) * target + tau * online after each actor update."""
    policy_noise: float = 0.5
    """Std of the Gaussian target-policy smoothing noise, as a fraction of `max_action` (the
    authors' actions lie in [-1, 1], so this is their absolute value)."""
    noise_clip: float = 0.2
    """Clip of that noise, as a fraction of `max_action`. Sic: the authors clipped below the std
    (Fujimoto used std 0.2, clip 0.5), so about 70 % of the smoothing noise saturates at the
    clip."""
    policy_freq: int = 2
    """Delay d: the actor and the targets are updated every `policy_freq` critic updates."""
    batch_size: int = 500
    """Mini-batch size of each update."""
    expl_noise: float = 0.1
    """Std of the Gaussian exploration noise while collecting, as a fraction of `max_action`
    (what callers pass to `training.run_training`)."""
    device: str = "cpu"
    """Torch device of the networks ("cpu", "cuda", "cuda:1", ...)."""
    bf16_autocast: bool = False
    """Run forward passes under bfloat16 autocast; weights, Adam state and losses stay fp32."""

    def __post_init__(self) -> None:
        # YAML and JSON give lists; a frozen dataclass needs object.__setattr__ to normalise.
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if not self.hidden or not all(_is_kind(h, int) and h > 0 for h in self.hidden):
            raise ValueError(
                f"hidden must be a non-empty tuple of positive ints, got {self.hidden}"
            )
        for name, (ok, what) in _CONFIG_RANGES.items():
            value = getattr(self, name)
            if not _is_kind(value, float) or not math.isfinite(value) or not ok(value):
                raise ValueError(f"{name} must be a finite number {what}, got {value!r}")
        for name in ("policy_freq", "batch_size"):
            value = getattr(self, name)
            if not _is_kind(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"device must be a torch device name, got {self.device!r}")
        if not isinstance(self.bf16_autocast, bool):
            raise ValueError(f"bf16_autocast must be a bool, got {self.bf16_autocast!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TD3Config:
        """Build a config from a plain dict (YAML, JSON), refusing unknown keys.

        Args:
            values: field name -> value; missing fields keep their defaults.

        Raises:
            ValueError: for an unknown key or an invalid value.
        """
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown TD3Config keys {sorted(unknown)}")
        return cls(**values)


class TransitionSampler(Protocol):
    """Anything `TD3.train` can draw mini-batches from (e.g. `ReplayBuffer`)."""

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        """Return (state, action, next_state, reward, not_done) float32 tensors of batch rows."""
        ...


def _uniform_init_(tensor: torch.Tensor, fan_in: int) -> None:
    # nn.Linear's default init, so the fused critic starts like two ordinary MLPs.
    bound = 1.0 / math.sqrt(fan_in)
    nn.init.uniform_(tensor, -bound, bound)


class Actor(nn.Module):
    """Deterministic policy: MLP with ReLU hidden layers, tanh output scaled to +-max_action.

    Args:
        state_dim: observation size.
        action_dim: action size.
        max_action: action bound; outputs lie in [-max_action, max_action].
        hidden: hidden layer widths.
    """

    def __init__(
        self, state_dim: int, action_dim: int, max_action: float,
        hidden: tuple[int, ...] = (400, 300),
    ) -> None:
        super().__init__()
        sizes = (state_dim, *hidden, action_dim)
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in itertools.pairwise(sizes))
        # Plain tuples: nn.Module attribute lookups and calls cost more Python time than a
        # one-state matmul. to(), load_state_dict() and deepcopy keep these the module's own.
        self._params = tuple((layer.weight, layer.bias) for layer in self.layers)
        self.state_dim = state_dim
        self.max_action = float(max_action)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """Map a (batch, state_dim) tensor to (batch, action_dim) actions."""
        x = state
        for weight, bias in self._params[:-1]:
            # In place: addmm's backward does not need its output, so this saves a buffer.
            x = torch.addmm(bias, x, weight.t()).relu_()
        weight, bias = self._params[-1]
        return torch.addmm(bias, x, weight.t()).tanh_().mul(self.max_action)

    @torch.inference_mode()
    def act(self, state: np.ndarray) -> np.ndarray:
        """Deterministic action(s) for numpy state(s), without autograd bookkeeping.

        Args:
            state: one state of shape (state_dim,) or a batch of shape (n, state_dim).

        Returns:
            float32 action(s) of shape (action_dim,) or (n, action_dim).

        Raises:
            ValueError: if the state has the wrong shape or a non-finite value.
        """
        array = np.ascontiguousarray(state, dtype=np.float32)
        if array.shape[-1:] != (self.state_dim,) or array.ndim > 2:
            raise ValueError(
                f"state must have shape ({self.state_dim},) or (n, {self.state_dim}), "
                f"got {array.shape}"
            )
        if not np.isfinite(array).all():
            raise ValueError(f"state holds non-finite values (NaN or inf): {array}")
        x = torch.from_numpy(array).to(self._params[0][0].device)
        out = self.forward(x.unsqueeze(0) if array.ndim == 1 else x).cpu().numpy()
        return out[0] if array.ndim == 1 else out


class Critic(nn.Module):
    """Both TD3 Q heads fused in one module: each layer's weights are stacked along a leading
    head axis and evaluated with one batched matmul, halving kernel launches and optimiser
    tensors compared with two separate MLPs.

    Args:
        state_dim: observation size.
        action_dim: action size.
        hidden: hidden layer widths of each head.
        n_heads: number of Q heads (2 for clipped double-Q).
    """

    def __init__(
        self, state_dim: int, action_dim: int, hidden: tuple[int, ...] = (400, 300),
        n_heads: int = 2,
    ) -> None:
        super().__init__()
        sizes = (state_dim + action_dim, *hidden, 1)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            weight = torch.empty(n_heads, fan_in, fan_out)
            bias = torch.empty(n_heads, 1, fan_out)
            _uniform_init_(weight, fan_in)
            _uniform_init_(bias, fan_in)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))
        # Plain tuples: indexing a ParameterList costs more Python time than a small layer's
        # matmul. to(), load_state_dict() and deepcopy keep these the module's own Parameters.
        self._layers = tuple(zip(self.weights, self.biases, strict=True))
        self.n_heads = n_heads

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q values of all heads, shape (n_heads, batch, 1)."""
        x = torch.cat((state, action), dim=1)
        h = x.expand(self.n_heads, *x.shape)
        for weight, bias in self._layers[:-1]:
            # In place, as in Actor: baddbmm's backward does not need its output.
            h = torch.baddbmm(bias, h, weight).relu_()
        weight, bias = self._layers[-1]
        return torch.baddbmm(bias, h, weight)

    def q1(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q value of the first head only, shape (batch, 1); the actor's objective."""
        h = torch.cat((state, action), dim=1)
        for weight, bias in self._layers[:-1]:
            h = torch.addmm(bias[0], h, weight[0]).relu_()
        weight, bias = self._layers[-1]
        return torch.addmm(bias[0], h, weight[0])


def _adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    # The fused kernel does one pass over all tensors; older builds lack it for some devices.
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except RuntimeError:
        return torch.optim.Adam(params, lr=lr)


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


class TD3:
    """Twin Delayed DDPG agent with the interface of the authors' code.

    Args:
        state_dim: observation size.
        action_dim: action size.
        max_action: symmetric action bound.
        config: hyper-parameters; `TD3Config()` (the authors' values) when omitted.
    """

    def __init__(
        self, state_dim: int, action_dim: int, max_action: float,
        config: TD3Config | None = None,
    ) -> None:
        for name, value in (("state_dim", state_dim), ("action_dim", action_dim)):
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not (math.isfinite(max_action) and max_action > 0):
            raise ValueError(f"max_action must be finite and > 0, got {max_action}")
        self.config = config if config is not None else TD3Config()
        self.state_dim = state_dim
        self.action_dim = action_dim
        self.max_action = float(max_action)
        self.device = torch.device(self.config.device)
        hidden = self.config.hidden

        self.actor = Actor(state_dim, action_dim, max_action, hidden).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.actor_optimizer = _adam(self.actor.parameters(), self.config.lr)
        self.critic = Critic(state_dim, action_dim, hidden).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.critic_optimizer = _adam(self.critic.parameters(), self.config.lr)
        self.total_it = 0

        self._actor_params = list(self.actor.parameters())
        self._online_params = self._actor_params + list(self.critic.parameters())
        self._target_params = list(self.actor_target.parameters()) + list(
            self.critic_target.parameters()
        )

    def _autocast(self) -> AbstractContextManager[Any]:
        if self.config.bf16_autocast:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    def _check_batch(self, batch: tuple[torch.Tensor, ...], batch_size: int) -> None:
        # A (batch,) reward would broadcast against (batch, 1) Q values into a silent
        # (batch, batch) target, so shapes are checked on every draw (a few microseconds).
        widths = (self.state_dim, self.action_dim, self.state_dim, 1, 1)
        for name, tensor, width in zip(_BATCH_NAMES, batch, widths, strict=True):
            if tensor.shape != (batch_size, width) or tensor.dtype != torch.float32:
                raise ValueError(
                    f"sampled {name} is {tensor.dtype} {tuple(tensor.shape)}, expected "
                    f"torch.float32 {(batch_size, width)}"
                )

    def select_action(self, state: np.ndarray) -> np.ndarray:
        """Deterministic action of the current actor (no exploration noise).

        Args:
            state: one state (state_dim,) or a batch (n, state_dim).

        Returns:
            float32 numpy action(s), (action_dim,) or (n, action_dim).
        """
        return self.actor.act(state)

    def train(
        self,
        replay_buffer: TransitionSampler,
        iterations: int,
        batch_size: int | None = None,
        discount: float | None = None,
        tau: float | None = None,
        policy_noise: float | None = None,
        noise_clip: float | None = None,
        policy_freq: int | None = None,
    ) -> dict[str, float]:
        """Run `iterations` TD3 updates; any argument left as None takes the config's value.

        Each update: critic regression on the clipped double-Q target with smoothed target
        actions; every `policy_freq`-th update (counted over the agent's lifetime, as in
        Fujimoto's TD3.py) also an actor step and Polyak averaging of both target networks.

        Args:
            replay_buffer: source of mini-batches.
            iterations: number of critic updates to run (0 does nothing).
            batch_size: mini-batch size.
            discount: discount factor gamma.
            tau: Polyak factor.
            policy_noise: target smoothing noise std, fraction of max_action.
            noise_clip: target smoothing noise clip, fraction of max_action.
            policy_freq: actor update delay.

        Returns:
            {"critic_loss": mean critic loss, "actor_loss": mean actor loss (only when an actor
            step happened), "updates": critic updates done, "actor_updates": actor steps done}.
        """
        cfg = self.config
        batch_size = cfg.batch_size if batch_size is None else batch_size
        discount = cfg.discount if discount is None else discount
        tau = cfg.tau if tau is None else tau
        policy_freq = cfg.policy_freq if policy_freq is None else policy_freq
        noise_std = (cfg.policy_noise if policy_noise is None else policy_noise) * self.max_action
        clip = (cfg.noise_clip if noise_clip is None else noise_clip) * self.max_action
        if iterations < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations}")

        # Losses accumulate as tensors so the loop never waits on a device sync (.item()).
        critic_sum = torch.zeros((), device=self.device)
        actor_sum = torch.zeros((), device=self.device)
        actor_updates = 0
        for _ in range(iterations):
            self.total_it += 1
            batch = replay_buffer.sample(batch_size)
            self._check_batch(batch, batch_size)
            state, action, next_state, reward, not_done = (
                t.to(self.device, non_blocking=True) for t in batch
            )

            with torch.no_grad(), self._autocast():
                noise = (torch.randn_like(action) * noise_std).clamp_(-clip, clip)
                next_action = (self.actor_target(next_state) + noise).clamp_(
                    -self.max_action, self.max_action
                )
                target_q = self.critic_target(next_state, next_action).amin(dim=0).float()
            target_q = reward + not_done * discount * target_q

            with self._autocast():
                current_q = self.critic(state, action)
            # Sum over heads of each head's MSE, i.e. Fujimoto's mse(Q1) + mse(Q2).
            critic_loss = (current_q.float() - target_q).square().mean(dim=(1, 2)).sum()
            self.critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward()
            self.critic_optimizer.step()
            critic_sum += critic_loss.detach()

            if self.total_it % policy_freq == 0:
                with self._autocast():
                    actor_loss = -self.critic.q1(state, self.actor(state)).float().mean()
                # Only the actor's gradients are wanted; autograd.grad skips the critic's weight
                # gradients that backward() would compute and the next critic step would discard.
                grads = torch.autograd.grad(actor_loss, self._actor_params)
                for param, grad in zip(self._actor_params, grads, strict=True):
                    param.grad = grad
                self.actor_optimizer.step()
                actor_sum += actor_loss.detach()
                actor_updates += 1
                with torch.no_grad():
                    torch._foreach_lerp_(self._target_params, self._online_params, tau)

        stats: dict[str, float] = {"updates": iterations, "actor_updates": actor_updates}
        if iterations:
            stats["critic_loss"] = critic_sum.item() / iterations
        if actor_updates:
            stats["actor_loss"] = actor_sum.item() / actor_updates
        return stats

    # ----------------------------------------------------------------------------- checkpoints

    def save(self, directory: str | os.PathLike[str], *, metadata: Mapping[str, Any]) -> Path:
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
            module, optimizer = getattr(self, name), getattr(self, f"{name}_optimizer")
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
            "config": asdict(self.config),
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "max_action": self.max_action,
            **required,
            "total_it": self.total_it,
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
            _atomic_save(getattr(self, name).state_dict(), path / f"{name}.safetensors")
        _atomic_save(optim_tensors, path / OPTIM_FILE)
        # policy.json goes last: a directory with it has complete tensor files.
        tmp = path / f".{POLICY_FILE}.tmp"
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, path / POLICY_FILE)
        return path

    @classmethod
    def load(
        cls, directory: str | os.PathLike[str], *, expected_layout_hash: str | None,
        device: str | None = None,
    ) -> tuple[TD3, PolicyInfo]:
        """Restore an agent (networks, targets, Adam state, update counter) to resume training.

        Args:
            directory: a checkpoint written by `save`.
            expected_layout_hash: refuse a policy trained on another observation layout; None
                skips the check.
            device: device to load onto; None uses the checkpoint's configured device.

        Returns:
            The agent and the checkpoint's `PolicyInfo`.

        Raises:
            CheckpointError: naming the missing file, bad key, tensor or hash.
        """
        path = Path(directory)
        _require_files(path, [POLICY_FILE, *(f"{n}.safetensors" for n in NETWORK_FILES),
                              OPTIM_FILE])
        info, optim_steps = _read_policy(path, expected_layout_hash)
        config = info.config
        if device is not None:
            config = replace(config, device=device)
        agent = cls(info.state_dim, info.action_dim, info.max_action, config)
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
        return agent, info


def load_actor_only(
    directory: str | os.PathLike[str], *, expected_layout_hash: str | None = None,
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
    actor = Actor(info.state_dim, info.action_dim, info.max_action, info.config.hidden)
    expected = {k: v.shape for k, v in actor.state_dict().items()}
    actor.load_state_dict(_read_tensors(path / "actor.safetensors", expected))
    return actor.to(device).eval().requires_grad_(False), info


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


def _is_kind(value: Any, kind: type) -> bool:
    # JSON has no int/float split (2.0 may come back as 2), bool is an int subclass, and
    # numpy scalars are Real / Integral without being float / int.
    if isinstance(value, bool):
        return False
    abstract = {float: Real, int: Integral}.get(kind, kind)
    return isinstance(value, abstract)


def _read_tensors(file: Path, expected: Mapping[str, torch.Size]) -> dict[str, torch.Tensor]:
    try:
        tensors = load_file(str(file))
    except SafetensorError as exc:
        raise CheckpointError(f"{file} is not a readable safetensors file: {exc}") from exc
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{file}: missing tensors {missing}, unexpected tensors {unexpected}"
        )
    for key, shape in expected.items():
        tensor = tensors[key]
        if tensor.shape != shape:
            raise CheckpointError(
                f"{file}: tensor {key!r} has shape {tuple(tensor.shape)}, expected {tuple(shape)}"
            )
        if tensor.dtype != torch.float32:
            raise CheckpointError(
                f"{file}: tensor {key!r} has dtype {tensor.dtype}, expected torch.float32"
            )
        bad = int((~torch.isfinite(tensor)).sum())
        if bad:
            raise CheckpointError(
                f"{file}: tensor {key!r} has {bad} non-finite values (NaN or inf)"
            )
    return tensors
