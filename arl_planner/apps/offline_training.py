"""``arl train --from-bag``: offline batch learning from recorded drives."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from arl_planner.bag.bag import BagError
from arl_planner.bag.bag_eval import bag_transitions
from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import load_trainable, save_agent
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.stream import Transition


class _TransitionTable:
    """Transitions in float32 blocks (what a replay buffer holds, without per-object cost)."""

    BLOCK = 4096

    def __init__(self, state_dim: int, action_dim: int) -> None:
        self.dims = (state_dim, action_dim, state_dim, 1, 1)
        self.blocks: list[list[np.ndarray]] = []
        self.n = 0

    def add(self, t: Transition) -> None:
        row = self.n % self.BLOCK
        if row == 0:
            self.blocks.append([np.zeros((self.BLOCK, d), np.float32) for d in self.dims])
        for array, value in zip(self.blocks[-1], (t.state, t.action, t.next_state, t.reward,
                                                  float(t.done)), strict=True):
            array[row] = value
        self.n += 1

    def into(self, buffer: Any) -> None:
        """Add every transition to ``buffer`` in order, freeing the blocks as it goes."""
        left = self.n
        while self.blocks:
            arrays = self.blocks.pop(0)
            rows = min(self.BLOCK, left)
            buffer.add_batch(*(a[:rows] for a in arrays))
            left -= rows


def train_from_bags(bags: list[Path], init: Path, out: Path, *, updates: int,
                    seed: int = 0) -> dict[str, Any]:
    """Offline batch learning from logged drives: fill a replay buffer with every recorded
    transition of ``bags`` (streamed: no bag's frames are held) and run ``updates`` TD3
    updates, starting from checkpoint ``init``.

    Returns:
        A summary: transitions, the critic loss of the first and of the last update chunk, and
        the checkpoint written to ``out``.

    Raises:
        BagError: If a bag cannot be read or holds no transitions.
        ValueError: If ``updates`` < 1.
    """
    if updates < 1:
        raise ValueError(f"updates={updates}, expected >= 1")
    layout = default_layout()
    table = _TransitionTable(layout.size, 2)
    for bag in bags:
        for t in bag_transitions(bag):
            table.add(t)
    if not table.n:
        raise BagError(f"the bags {[str(b) for b in bags]} hold no complete transition")
    agent, info = load_trainable(init, layout=layout)
    buffer = ReplayBuffer(layout.size, 2, table.n, seed=seed)
    transitions = table.n
    table.into(buffer)
    chunk = max(1, updates // 10)
    losses, done = [], 0
    while done < updates:
        n = min(chunk, updates - done)
        losses.append(agent.train(buffer, n)["critic_loss"])
        done += n
    save_agent(agent, out, metadata={"observation_layout_hash": layout.layout_hash,
                              "train_avg_reward": info.train_avg_reward,
                              "steps_trained": info.steps_trained,
                              "offline": {"from_bags": [str(b) for b in bags], "init": str(init),
                                          "transitions": transitions, "updates": updates,
                                          "seed": seed}})
    return {"transitions": transitions, "updates": updates,
            "critic_loss_first": losses[0], "critic_loss_last": losses[-1], "out": str(out)}
