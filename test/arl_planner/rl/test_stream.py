"""Frame assembly by stamp, transitions from the stream, and the online learner."""

import platform
import time

import numpy as np
import pytest
import torch

from arl_planner.contract.config import ConfigError, config_dir, load_yaml
from arl_planner.contract.topics import default_topics, parse_topics
from arl_planner.rl import online_learner
from arl_planner.rl.checkpoint import PolicyInfo, load_agent
from arl_planner.rl.online_learner import OnlineLearner
from arl_planner.rl.stream import FrameAssembler, Transition, TransitionCollector
from arl_planner.rl.td3 import TD3, TD3Config


def small_learner(reward: float = 1.0, transitions: int = 10) -> tuple[TD3, OnlineLearner]:
    """A small TD3 and its online learner holding ``transitions`` random ones of ``reward``."""
    agent = TD3(4, 2, 1.0, TD3Config(hidden=(8,), batch_size=8))
    info = PolicyInfo(config=agent.config, state_dim=4, action_dim=2, max_action=1.0,
                      observation_layout_hash="h", train_avg_reward=1.0, steps_trained=5,
                      total_it=0, metadata={})
    learner = OnlineLearner(agent, info, capacity=100, min_transitions=0)
    rng = np.random.default_rng(0)
    for _ in range(transitions):
        learner.add(Transition(rng.random(4), rng.uniform(-1, 1, 2), rng.random(4), reward,
                               False))
    return agent, learner


def wait_for_session(learner: OnlineLearner) -> None:
    deadline = time.monotonic() + 30
    while learner.training and time.monotonic() < deadline:
        time.sleep(0.01)  # a thread has no event to wait on here; bounded poll


def test_assembler_completes_frames_in_any_order_and_again_when_repeated() -> None:
    asm = FrameAssembler(("a", "b"), keep=2)
    assert asm.add("a", 2, "a2") is None
    assert asm.add("a", 1, "a1") is None
    assert asm.newest_incomplete() == (2, ["b"])
    assert asm.add("b", 1, "b1") == {"a": "a1", "b": "b1"}
    assert asm.add("b", 2, "b2") == {"a": "a2", "b": "b2"}
    asm.add("a", 2, "a2")
    assert asm.add("b", 2, "b2") is not None  # a repeated frame is answered again
    for stamp in (5, 6, 7):
        asm.add("a", stamp, stamp)
    assert asm.newest_incomplete() == (7, ["b"])
    asm.discard_up_to(7)
    assert asm.newest_incomplete() is None
    with pytest.raises(ValueError, match="not a frame part"):
        asm.add("c", 1, None)


def test_collector_joins_observations_and_step_reports_once() -> None:
    col = TransitionCollector()
    o0, o1 = np.zeros(3, np.float32), np.ones(3, np.float32)
    assert col.observation(0, o0, [0.0, 0.0]) is None
    step = {"previous_stamp_ns": "0", "reward": "0.5", "terminated": "True"}
    assert col.step(100, step) is None
    t = col.observation(100, o1, [0.25, -1.0])
    assert isinstance(t, Transition) and t.reward == 0.5 and t.done
    np.testing.assert_array_equal(t.state, o0)
    np.testing.assert_array_equal(t.action, [0.25, -1.0])
    assert col.observation(100, o1, [0.25, -1.0]) is None  # repeated frame: no duplicate


def test_learner_refuses_until_enough_transitions_then_swaps_a_new_actor(tmp_path,
                                                                         monkeypatch) -> None:
    trims = []
    monkeypatch.setattr(online_learner, "release_free_heap", lambda: trims.append(1))
    _, empty = small_learner(transitions=0)
    ok, why = empty.start(5)
    assert not ok and "too few transitions" in why and "0" in why
    _, learner = small_learner()
    old = learner.actor
    ok, why = learner.start(5, save_dir=tmp_path / "saved")
    assert ok, why
    wait_for_session(learner)
    assert learner.version == 1 and learner.updates_done == 5 and learner.actor is not old
    assert learner.state == "idle" and "saved to" in learner.last_message
    assert trims == [1]  # the session gave its freed heap back
    _, saved = load_agent(tmp_path / "saved", expected_layout_hash="h")
    assert saved.steps_trained == 15 and saved.metadata["policy_version"] == 1


def test_topics_config_is_validated() -> None:
    assert default_topics().services["retrain"].name == "/arl_planner/retrain"
    frames = load_yaml(config_dir() / "topics.yaml")["frames"]
    with pytest.raises(ConfigError, match="depth"):
        parse_topics({"topics": {"x": {"name": "/x", "type": "std_msgs/msg/Empty", "qos": {
            "reliability": "reliable", "durability": "volatile", "history": "keep_last",
            "depth": 0}}}, "services": {}, "frames": frames}, "t.yaml")
    with pytest.raises(ConfigError, match="missing"):
        parse_topics({"topics": {}, "services": {}, "frames": frames}, "t.yaml")


@pytest.mark.parametrize(("values", "message"), [
    ({"previous_stamp_ns": "1", "reward": "nan", "terminated": "False"},
     "reward 'nan' is not a finite float32"),
    ({"previous_stamp_ns": "1", "reward": "1e39", "terminated": "False"},
     "reward '1e39' is not a finite float32"),
    ({"previous_stamp_ns": "1", "reward": "abc", "terminated": "False"},
     "reward 'abc': expected an int and a number"),
    ({"previous_stamp_ns": "1", "reward": "1.0"}, r"lacks \['terminated'\]"),
    ({"previous_stamp_ns": "1", "reward": "1.0", "terminated": "yes"},
     "terminated 'yes', expected 'True' or 'False'"),
])
def test_a_bad_step_report_is_refused_and_not_kept(values, message):
    collector = TransitionCollector()
    collector.observation(1, np.zeros(3, np.float32), np.zeros(2))
    with pytest.raises(ValueError, match=message):
        collector.step(2, values)
    # The next good report still links.
    collector.observation(2, np.ones(3, np.float32), np.zeros(2))
    good = collector.step(2, {"previous_stamp_ns": "1", "reward": "0.5", "terminated": "False"})
    assert good is not None and good.reward == 0.5


def test_a_session_that_diverges_is_rolled_back_and_not_saved(tmp_path, monkeypatch) -> None:
    trims = []
    monkeypatch.setattr(online_learner, "release_free_heap", lambda: trims.append(1))
    torch.manual_seed(0)
    # finite float32 rewards whose squares overflow the critic loss
    agent, learner = small_learner(reward=1e30)
    weights = [p.detach().clone() for p in agent.critic.parameters()]
    old = learner.actor
    assert learner.start(5, save_dir=tmp_path / "saved")[0]
    wait_for_session(learner)
    assert learner.state == "failed" and "diverged" in learner.last_message, learner.last_message
    assert learner.version == 0 and learner.actor is old and agent.total_it == 0
    assert all(torch.equal(p, q) for p, q in zip(agent.critic.parameters(), weights, strict=True))
    assert not (tmp_path / "saved").exists()
    assert trims == [1]  # a failed session frees its heap too


def test_release_free_heap_calls_the_c_librarys_trim_where_there_is_one() -> None:
    # glibc (the C library of every Linux these wheels run on) has malloc_trim; elsewhere it
    # is a no-op.
    glibc = platform.libc_ver()[0] == "glibc"
    assert online_learner.release_free_heap() is glibc


def test_a_session_with_finite_losses_but_non_finite_weights_is_rolled_back(monkeypatch) -> None:
    agent, learner = small_learner()
    actor_weights = [p.detach().clone() for p in agent.actor.parameters()]

    def poisoned_train(_buffer, _updates):  # finite losses, one NaN weight in the actor
        with torch.no_grad():
            next(agent.actor.parameters()).view(-1)[0] = float("nan")
        return {"critic_loss": 0.5, "actor_loss": -1.0}

    monkeypatch.setattr(agent, "train", poisoned_train)
    old = learner.actor
    assert learner.start(5)[0]
    learner._thread.join(30)
    assert learner.state == "failed" and "non-finite actor weights" in learner.last_message
    assert learner.version == 0 and learner.actor is old
    assert all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), actor_weights,
                                                 strict=True))
