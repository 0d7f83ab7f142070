"""TD3 (Fujimoto et al., 2018) as the paper's authors ran it: the hyper-parameters and the agent,
its update written out by hand as batched bf16 matmuls against float32 master weights (where
bf16 is native; float32 elsewhere). The
networks are in `networks`, the checkpoint format in `checkpoint`."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, cast, overload

import numpy as np
import torch
from torch import nn

from arl_planner.contract.config import Config, ConfigError, field
from arl_planner.contract.config import from_dict as _from_dict
from arl_planner.rl.networks import Actor, Critic

NETWORK_FILES = ("actor", "critic", "actor_target", "critic_target")
"""The agent's four networks, as checkpoints and the update name them."""
_BATCH_NAMES = ("state", "action", "next_state", "reward", "not_done")
_COMPUTE_DTYPES = {"bf16": torch.bfloat16, "fp32": torch.float32}
PRECISIONS = ("auto", *_COMPUTE_DTYPES)


def resolve_precision(precision: str, device: torch.device) -> str:
    """The arithmetic ``precision`` means on ``device``: "auto" is "bf16" where bfloat16 is
    native (a CUDA GPU that supports it, a CPU with AMX or AVX512-BF16) and "fp32" elsewhere,
    where emulated bf16 matmuls are many times slower (60x for 256-256 on an AVX2-only EPYC)."""
    if precision != "auto":
        return precision
    if device.type == "cuda":
        native = torch.cuda.is_bf16_supported()
    else:
        native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    return "bf16" if native else "fp32"


@dataclass(frozen=True)
class TD3Config(Config):
    """TD3 hyper-parameters; the defaults are the values the paper's authors ran."""

    hidden: tuple[int, ...] = field(
        default=(400, 300), ge=1, nonempty=True,
        doc="Hidden layer widths of the actor and of each critic head (ReLU between layers).")
    lr: float = field(
        default=1e-3, gt=0.0,
        doc="Adam learning rate for actor and critic (Adam's other settings are torch's "
            "defaults).")
    discount: float = field(default=0.99, ge=0.0, le=1.0,
                            doc="Discount factor gamma of the TD target.")
    tau: float = field(
        default=0.005, gt=0.0, le=1.0,
        doc="Polyak factor: target <- (1 - tau) * target + tau * online after each actor "
            "update.")
    policy_noise: float = field(
        default=0.5, ge=0.0,
        doc="Std of the Gaussian target-policy smoothing noise, as a fraction of `max_action` "
            "(the authors' actions lie in [-1, 1], so this is their absolute value).")
    noise_clip: float = field(
        default=0.2, ge=0.0,
        doc="Clip of that noise, as a fraction of `max_action`. Sic: the authors clipped below "
            "the std (Fujimoto used std 0.2, clip 0.5), so about 70 % of the smoothing noise "
            "saturates at the clip.")
    policy_freq: int = field(
        default=2, ge=1,
        doc="Delay d: the actor and the targets are updated every `policy_freq` critic "
            "updates.")
    batch_size: int = field(default=500, ge=1, doc="Mini-batch size of each update.")
    expl_noise: float = field(
        default=0.1, ge=0.0,
        doc="Std of the Gaussian exploration noise while collecting, as a fraction of "
            "`max_action` (what callers pass to `training.run_training`).")
    device: str = field(default="cpu", nonempty=True,
                        doc='Torch device of the networks ("cpu", "cuda", "cuda:1", ...).')
    precision: str = field(
        default="auto", choices=PRECISIONS,
        doc='Arithmetic of the update: "bf16" runs its matmuls in bfloat16 (AMX on recent '
            "Intel CPUs, tensor cores on GPUs) against bf16 copies of the weights, refreshed "
            'after each optimiser step; "fp32" runs everything in float32, the same update as '
            "before bf16. Either way the weights, Adam state, Q values, losses and checkpoints "
            'are float32, and so is `select_action`. "auto" (the default) is "bf16" where the '
            'device has native bf16 and "fp32" elsewhere (`resolve_precision`): on a CPU '
            "without AMX or AVX512-BF16, bf16 is emulated and many times slower; the agent's "
            "`precision` says which it runs.")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], where: str = "TD3Config") -> TD3Config:
        """Build a config from a plain dict (YAML, JSON), refusing unknown keys.

        Args:
            values: field name -> value; missing fields keep their defaults.
            where: The dict's location, for error messages.

        Raises:
            ConfigError: for an unknown key or an invalid value.
        """
        values = dict(values)
        if "bf16_autocast" in values:  # configs written before `precision` replaced it
            legacy = values.pop("bf16_autocast")
            if not isinstance(legacy, bool) or "precision" in values:
                raise ConfigError(
                    f"{where}: bf16_autocast (an older name of precision) must be a bool given "
                    f"without precision, got {legacy!r}"
                )
            values["precision"] = "bf16" if legacy else "fp32"
        return _from_dict(cls, values, where)


class TransitionSampler(Protocol):
    """Anything `TD3.train` can draw mini-batches from (e.g. `ReplayBuffer`)."""

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        """Return (state, action, next_state, reward, not_done) float32 tensors of batch rows."""
        ...


def _adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    # The fused kernel does one pass over all tensors; older builds lack it for some devices.
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except RuntimeError:
        return torch.optim.Adam(params, lr=lr)


_INT_OF = {torch.bfloat16: torch.int16, torch.float32: torch.int32}
_THRESHOLD_BACKWARD: Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor] = (
    torch.ops.aten.threshold_backward.default
)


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
            assert self.fp32_output is not None, "fp32=True needs the float32 output copy"
            return torch.bmm(acts[-1][lanes].float(), self.fp32_output[lanes])
        return torch.bmm(acts[-1][lanes], self.weights[-1][lanes]).float()

    @overload
    def backward(
        self, acts: list[torch.Tensor], grad: torch.Tensor, lanes: slice = ..., *,
        weight_grads: bool = ..., input_columns: slice,
    ) -> torch.Tensor: ...

    @overload
    def backward(
        self, acts: list[torch.Tensor], grad: torch.Tensor, lanes: slice = ..., *,
        weight_grads: bool = ..., input_columns: None = ...,
    ) -> None: ...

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
        for layer in cast("Iterable[nn.Linear]", actor.layers):  # Actor's layers are Linear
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
            weight: torch.Tensor = critic.weights[layer]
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

        self._online_params: list[torch.Tensor] = [*self.actor.parameters(),
                                                    *self.critic.parameters()]
        self._target_params: list[torch.Tensor] = [*self.actor_target.parameters(),
                                                    *self.critic_target.parameters()]
        self.precision = resolve_precision(self.config.precision, self.device)
        """The update's arithmetic, "bf16" or "fp32": the config's, "auto" resolved here."""
        self._compute = _ComputeCopies(self, _COMPUTE_DTYPES[self.precision])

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
        The arithmetic is `precision`'s; the gradients are written out by hand (the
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
