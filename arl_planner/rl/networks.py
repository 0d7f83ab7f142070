"""The TD3 networks: the actor and the fused twin critic (both heads evaluated by one batched
matmul), in float32, initialised as nn.Linear is."""

from __future__ import annotations

import itertools
import math
from typing import cast

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

MAX_WIDTH = 8192
"""The widest layer (input, hidden or output) a network may have."""
MAX_HIDDEN_LAYERS = 8
"""The most hidden layers a network may have."""
MAX_PARAMETERS = 50_000_000
"""The most float32 parameters one network (the actor, or the critic with all its heads) may
hold: 200 MB, some fifty times the paper's 400-300 networks. An agent keeps four networks and
Adam's two moments of two of them, about six times this."""


def check_size(state_dim: int, action_dim: int, hidden: tuple[int, ...], *,
               heads: int = 1) -> int:
    """The parameter count of an MLP ``state_dim -> hidden... -> action_dim`` (``heads``
    stacked copies), computed before anything is allocated.

    Raises:
        ValueError: Naming the sizes, the limit and the bytes it would take, for a size that is
            not a positive int, more than ``MAX_HIDDEN_LAYERS`` hidden layers, a layer wider
            than ``MAX_WIDTH`` or more than ``MAX_PARAMETERS`` parameters.
    """
    sizes = (state_dim, *hidden, action_dim)
    if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in sizes) or \
            not (isinstance(heads, int) and heads > 0):
        raise ValueError(f"network sizes {state_dim} -> {list(hidden)} -> {action_dim} "
                         f"(heads {heads!r}) must be positive ints")
    if len(hidden) > MAX_HIDDEN_LAYERS:
        raise ValueError(f"hidden {list(hidden)} has {len(hidden)} layers, more than the limit "
                         f"of {MAX_HIDDEN_LAYERS}")
    if max(sizes) > MAX_WIDTH:
        raise ValueError(f"network sizes {state_dim} -> {list(hidden)} -> {action_dim}: a layer "
                         f"of {max(sizes)} units is wider than the limit of {MAX_WIDTH}")
    count = heads * sum((fan_in + 1) * fan_out for fan_in, fan_out in itertools.pairwise(sizes))
    if count > MAX_PARAMETERS:
        raise ValueError(f"network sizes {state_dim} -> {list(hidden)} -> {action_dim} (heads "
                         f"{heads}) hold {count} parameters ({4 * count} bytes of float32), "
                         f"more than the limit of {MAX_PARAMETERS} ({4 * MAX_PARAMETERS} bytes)")
    return count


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

    Raises:
        ValueError: For sizes beyond the limits of :func:`check_size`, before any allocation.
    """

    def __init__(
        self, state_dim: int, action_dim: int, max_action: float,
        hidden: tuple[int, ...] = (400, 300),
    ) -> None:
        check_size(state_dim, action_dim, tuple(hidden))  # before anything is allocated
        super().__init__()
        sizes = (state_dim, *hidden, action_dim)
        linears = [nn.Linear(i, o) for i, o in itertools.pairwise(sizes)]
        self.layers = nn.ModuleList(linears)
        # Plain tuples: nn.Module attribute lookups and calls cost more Python time than a
        # one-state matmul. to(), load_state_dict() and deepcopy keep these the module's own.
        self._params = tuple((layer.weight, layer.bias) for layer in linears)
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
    def act(self, state: np.ndarray) -> npt.NDArray[np.float32]:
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
            # Row 0 of a (1, action_dim) float32 array: an array, not a scalar.
            return cast("npt.NDArray[np.float32]", self.forward(x.unsqueeze(0)).cpu().numpy()[0])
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

    Raises:
        ValueError: For sizes beyond the limits of :func:`check_size`, before any allocation.
    """

    def __init__(
        self, state_dim: int, action_dim: int, hidden: tuple[int, ...] = (400, 300),
        n_heads: int = 2,
    ) -> None:
        check_size(state_dim + action_dim, 1, tuple(hidden), heads=n_heads)  # before allocating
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
