"""TD3 (Fujimoto et al., 2018) as the paper's authors ran it: actor, fused twin critic, agent (its
update written out by hand as batched bf16 matmuls against float32 master weights), and
safetensors checkpoints that refuse to load anything inconsistent."""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping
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
_COMPUTE_DTYPES = {"bf16": torch.bfloat16, "fp32": torch.float32}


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
    precision: str = "bf16"
    """Arithmetic of the update: "bf16" runs its matmuls in bfloat16 (AMX on recent Intel CPUs,
    tensor cores on GPUs) against bf16 copies of the weights, refreshed after each optimiser
    step; "fp32" runs everything in float32, the same update as before bf16. Either way the
    weights, Adam state, Q values, losses and checkpoints are float32, and so is
    `select_action`. On a CPU without native bf16 (no AMX or AVX512-BF16), and for small
    networks, "fp32" is faster."""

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
        if not isinstance(self.precision, str) or self.precision not in _COMPUTE_DTYPES:
            raise ValueError(
                f"precision must be one of {', '.join(map(repr, _COMPUTE_DTYPES))}, got "
                f"{self.precision!r}"
            )

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TD3Config:
        """Build a config from a plain dict (YAML, JSON), refusing unknown keys.

        Args:
            values: field name -> value; missing fields keep their defaults.

        Raises:
            ValueError: for an unknown key or an invalid value.
        """
        values = dict(values)
        if "bf16_autocast" in values:  # configs written before `precision` replaced it
            legacy = values.pop("bf16_autocast")
            if not isinstance(legacy, bool) or "precision" in values:
                raise ValueError(
                    f"bf16_autocast (an older name of precision) must be a bool given without "
                    f"precision, got {legacy!r}"
                )
            values["precision"] = "bf16" if legacy else "fp32"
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
        if array.ndim == 2:
            return self.forward(x).cpu().numpy()
        # One state's matmuls are too small to split: a second thread only adds its wake-up
        # (on a busy core, a scheduler tick) to the latency. With OpenMP, torch's thread count
        # is the calling thread's own, so a learner training in another thread keeps its own.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self.forward(x.unsqueeze(0)).cpu().numpy()[0]
        finally:
            torch.set_num_threads(threads)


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


_INT_OF = {torch.bfloat16: torch.int16, torch.float32: torch.int32}
_THRESHOLD_BACKWARD = torch.ops.aten.threshold_backward.default


def _relu_(x: torch.Tensor) -> torch.Tensor:
    # On the bit pattern: a float with the sign bit set is a negative int, so clamping the int
    # view at 0 is ReLU (exactly; -0.0 becomes +0.0), at the speed of an integer kernel (torch's
    # bf16 ReLU converts every element to float and back, several times slower).
    x.view(_INT_OF[x.dtype]).clamp_min_(0)
    return x


def _relu_grad(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    # grad where the ReLU's output is > 0, else 0; the bit trick of `_relu_` again.
    ints = _INT_OF[grad.dtype]
    return _THRESHOLD_BACKWARD(grad.view(ints), out.view(ints), 0).view(grad.dtype)


def _with_ones(lanes: int, batch: int, width: int, like: torch.Tensor) -> torch.Tensor:
    # A (lanes, batch, width + 1) input buffer of `like`'s dtype and device whose last column is
    # 1: the input that multiplies the bias row of the next layer's weights.
    out = like.new_empty((lanes, batch, width + 1))
    out[..., width] = 1
    return out


@dataclass(frozen=True)
class _Mlp:
    """Lanes of equally shaped MLPs (the critic's heads, or one actor) as `TD3.train` runs
    them, forward and backward written out by hand: each layer is one batched matmul in the
    compute dtype, its bias the last row of its weights against a column of ones in its input;
    ReLU between layers.
    """

    weights: list[torch.Tensor]
    """(lanes, in + 1, out) compute-dtype weights of each layer, bias last."""
    grads: list[torch.Tensor]
    """Where `backward` writes each layer's weight gradients (bias last), for the trained lanes:
    (lanes, in + 1, out), or (lanes, out, in + 1) when `output_major`; empty if untrained."""
    output_major: bool
    """The layout of the weights' storage and of `grads`: (out, in + 1) per lane (nn.Linear's)."""
    fp32_output: torch.Tensor | None
    """A float32 copy of the output layer's weights, for `output(fp32=True)`."""

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The activations for input `x` (n, batch, in + 1), ones in its last column, of the
        first n lanes: x and each hidden layer's output, with a column of ones appended."""
        acts = [x]
        for weight in self.weights[:-1]:
            weight = weight[:x.shape[0]]
            out = _with_ones(weight.shape[0], x.shape[1], weight.shape[2], x)
            acts.append(out)
            _relu_(torch.bmm(acts[-2], weight, out=out[..., :-1]))
        return acts

    def output(
        self, acts: list[torch.Tensor], lanes: slice = slice(None), *, fp32: bool = False
    ) -> torch.Tensor:
        """The output layer on the last activations of `forward` (or their `lanes`): in the
        compute dtype, or with `fp32` in float32 from the float32 copy; returned as float32."""
        if fp32:
            return torch.bmm(acts[-1][lanes].float(), self.fp32_output[lanes])
        return torch.bmm(acts[-1][lanes], self.weights[-1][lanes]).float()

    def backward(
        self, acts: list[torch.Tensor], grad: torch.Tensor, lanes: slice = slice(None), *,
        weight_grads: bool = True, input_columns: slice | None = None,
    ) -> torch.Tensor | None:
        """Back-propagate `grad` (d loss / d outputs of `lanes`) through the activations of one
        `forward`, writing the weight gradients of `lanes` when `weight_grads`.

        Returns:
            d loss / d x[..., input_columns] in float32, or None without input_columns.
        """
        acts = [a[lanes] for a in acts]
        grad = grad.to(acts[0].dtype)
        for i in range(len(self.weights) - 1, -1, -1):
            if weight_grads:
                if self.output_major:
                    torch.bmm(grad.transpose(1, 2), acts[i], out=self.grads[i][lanes])
                else:
                    torch.bmm(acts[i].transpose(1, 2), grad, out=self.grads[i][lanes])
            if i == 0:
                break
            weight = self.weights[i][lanes, :-1]  # without the bias row
            grad = _relu_grad(torch.bmm(grad, weight.transpose(1, 2)), acts[i][..., :-1])
        if input_columns is None:
            return None
        weight = self.weights[0][lanes, input_columns]
        return torch.bmm(grad, weight.transpose(1, 2)).float()


class _ComputeCopies:
    """The networks as `TD3.train` computes with them: `_Mlp`s over compute-dtype copies of the
    weights, refreshed from the float32 parameters after each optimiser step, and the buffers
    their gradients go to. The critic and its target are the lanes of one `_Mlp` (the online
    heads first), so the update evaluates all four heads in one batched matmul per layer.

    Args:
        agent: the agent whose actor, critic and targets are copied.
        dtype: the compute dtype.
    """

    def __init__(self, agent: TD3, dtype: torch.dtype) -> None:
        self.grads = {p: torch.zeros_like(p) for p in agent._online_params}
        """float32 gradient of each trained parameter, what Adam reads."""
        self.copies: dict[str, tuple[list[torch.Tensor], list[torch.Tensor]]] = {
            name: ([], []) for name in NETWORK_FILES
        }
        """Network name -> (compute-dtype views, float32 parameters they copy)."""
        self.staged: dict[str, tuple[list[torch.Tensor], list[torch.Tensor]]] = {
            "actor": ([], []), "critic": ([], [])
        }
        """Network name -> (float32 gradients, compute-dtype views the backward wrote)."""
        self.actor = self._actor(agent.actor, "actor", dtype)
        self.actor_target = self._actor(agent.actor_target, "actor_target", dtype)
        self.critics = self._critics(agent.critic, agent.critic_target, dtype)

    def _actor(self, actor: Actor, name: str, dtype: torch.dtype) -> _Mlp:
        # Each layer stored (1, out, in + 1) like nn.Linear's weight, so the copies are row by row.
        weights, grads = [], []
        for layer in actor.layers:
            fan_out, fan_in = layer.weight.shape
            weights.append(layer.weight.new_empty((1, fan_out, fan_in + 1), dtype=dtype))
            self._pair(self.copies[name], weights[-1][0, :, :fan_in], layer.weight)
            self._pair(self.copies[name], weights[-1][0, :, fan_in], layer.bias)
            if name in self.staged:
                grads.append(torch.empty_like(weights[-1]))
                self._pair(self.staged[name], self.grads[layer.weight], grads[-1][0, :, :fan_in])
                self._pair(self.staged[name], self.grads[layer.bias], grads[-1][0, :, fan_in])
        return _Mlp([w.transpose(1, 2) for w in weights], grads, output_major=True,
                    fp32_output=None)

    def _critics(self, critic: Critic, target: Critic, dtype: torch.dtype) -> _Mlp:
        # Lanes: the critic's heads, then the target's; each layer (lanes, in + 1, out).
        heads = critic.n_heads

        def copy(layer: int, kind: torch.dtype) -> torch.Tensor:
            weight = critic.weights[layer]
            fan_in = weight.shape[1]
            out = weight.new_empty((2 * heads, fan_in + 1, weight.shape[2]), dtype=kind)
            for name, module, lanes in (("critic", critic, slice(None, heads)),
                                        ("critic_target", target, slice(heads, None))):
                self._pair(self.copies[name], out[lanes, :fan_in], module.weights[layer])
                self._pair(self.copies[name], out[lanes, fan_in:], module.biases[layer])
            return out

        layers = range(len(critic.weights))
        weights = [copy(layer, dtype) for layer in layers]
        grads = [w.new_empty((heads, *w.shape[1:])) for w in weights]
        for weight, bias, grad in zip(critic.weights, critic.biases, grads, strict=True):
            fan_in = weight.shape[1]
            self._pair(self.staged["critic"], self.grads[weight], grad[:, :fan_in])
            self._pair(self.staged["critic"], self.grads[bias], grad[:, fan_in:])
        # The output layer in float32 too, for float32 Q values.
        return _Mlp(weights, grads, output_major=False,
                    fp32_output=copy(layers[-1], torch.float32))

    @staticmethod
    def _pair(lists: tuple[list[torch.Tensor], list[torch.Tensor]], dst: torch.Tensor,
              src: torch.Tensor) -> None:
        lists[0].append(dst)
        lists[1].append(src.detach())

    def refresh(self, *names: str) -> None:
        """Copy the float32 parameters of the named networks into their compute copies."""
        for name in names:
            torch._foreach_copy_(*self.copies[name])

    def step(self, name: str, optimizer: torch.optim.Optimizer) -> None:
        """Cast the gradients `_Mlp.backward` wrote, step the optimiser and refresh."""
        torch._foreach_copy_(*self.staged[name])
        optimizer.step()
        self.refresh(name)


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

        self._online_params = list(self.actor.parameters()) + list(self.critic.parameters())
        self._target_params = list(self.actor_target.parameters()) + list(
            self.critic_target.parameters()
        )
        self._compute = _ComputeCopies(self, _COMPUTE_DTYPES[self.config.precision])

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

    @torch.no_grad()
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
        The arithmetic is `config.precision`'s; the gradients are written out by hand (the
        fp32 update matches autograd's to float32 rounding).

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

        compute = self._compute
        compute.refresh(*NETWORK_FILES)  # the parameters may have been loaded or edited
        for param, grad in compute.grads.items():
            param.grad = grad
        actor, actor_target, critics = compute.actor, compute.actor_target, compute.critics
        like = critics.weights[0]  # dtype and device of the inputs
        heads = self.critic.n_heads
        online = slice(None, heads)
        state_dim, action_dim, max_action = self.state_dim, self.action_dim, self.max_action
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

            noise = (torch.randn_like(action) * noise_std).clamp_(-clip, clip)
            actor_input = _with_ones(1, batch_size, state_dim, like)
            actor_input[0, :, :-1] = next_state
            pre_tanh = actor_target.output(actor_target.forward(actor_input))[0]
            next_action = pre_tanh.tanh_().mul_(max_action).add_(noise)
            # One forward of all four heads: the online ones on (s, a), the targets' on (s', a').
            critic_input = _with_ones(2 * heads, batch_size, state_dim + action_dim, like)
            critic_input[online, :, :state_dim] = state
            critic_input[online, :, state_dim:-1] = action
            critic_input[heads:, :, :state_dim] = next_state
            critic_input[heads:, :, state_dim:-1] = next_action.clamp_(-max_action, max_action)
            acts = critics.forward(critic_input)
            # Q values in float32: a step's reward can be smaller than bf16's rounding of Q
            # (2^-9 of it), and targets rounded to bf16 stop the driving task from learning.
            q = critics.output(acts, fp32=True)
            target_q = torch.addcmul(reward, not_done, q[heads:].amin(dim=0), value=discount)

            # Sum over heads of each head's MSE, i.e. Fujimoto's mse(Q1) + mse(Q2).
            error = q[online].sub_(target_q)
            critic_sum += error.square().mean(dim=(1, 2)).sum()
            critics.backward(acts, error.mul_(2 / batch_size), online)
            compute.step("critic", self.critic_optimizer)

            if self.total_it % policy_freq == 0:
                # d(-mean Q1(s, max_action * tanh(u)))/du, through the just-updated critic.
                actor_input[0, :, :-1] = state
                actor_acts = actor.forward(actor_input)
                squashed = actor.output(actor_acts).tanh_()
                # Head 0's input: its (s, a) of the critic step, now with the actor's action.
                q1_input = critic_input[:1]
                q1_input[..., state_dim:-1] = squashed * max_action
                acts = critics.forward(q1_input)
                q1 = critics.output(acts, slice(1))
                actor_sum -= q1.mean()
                grad_action = critics.backward(
                    acts, torch.full_like(q1, -1 / batch_size), slice(1), weight_grads=False,
                    input_columns=slice(state_dim, -1),
                )
                actor.backward(actor_acts, grad_action.mul_(1 - squashed.square()) * max_action)
                compute.step("actor", self.actor_optimizer)
                actor_updates += 1
                torch._foreach_lerp_(self._target_params, self._online_params, tau)
                compute.refresh("actor_target", "critic_target")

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
