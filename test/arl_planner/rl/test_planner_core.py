"""The planner's decisions without ROS: policy loading and its fallbacks, one command per frame,
the watchdog, retrain spacing and cancellation, and the status."""

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from arl_planner.contract.observation import default_layout
from arl_planner.contract.outcomes import SAFE_COMMAND
from arl_planner.contract.topics import FRAME_TOPICS
from arl_planner.rl.planner_core import (
    LOG_REPEAT_S,
    DrivingPolicy,
    PlannerCore,
    Watchdog,
    load_driving_policy,
)
from arl_planner.rl.policy import DEFAULT_POLICY
from arl_planner.rl.stream import Transition
from arl_sim_bridge.stepper import Stepper

LAYOUT = default_layout()


def _core(policy: DrivingPolicy, **kwargs) -> PlannerCore:
    return PlannerCore(policy, LAYOUT, 0.0, **kwargs)


@pytest.fixture(scope="module")
def trainable() -> DrivingPolicy:
    policy = load_driving_policy("default", capacity=1000, min_transitions=0)
    assert policy.learner is not None and policy.refusal is None, policy
    return policy


def test_loading_falls_back_to_the_actor_then_refuses(tmp_path: Path) -> None:
    missing = load_driving_policy(str(tmp_path / "nowhere"), capacity=10, min_transitions=0)
    assert missing.driving_actor is None and "no checkpoint directory" in missing.refusal
    assert "safe commands only" in missing.refusal
    slim = tmp_path / "slim"
    slim.mkdir()
    for name in ("actor.safetensors", "policy.json"):
        shutil.copy(DEFAULT_POLICY / name, slim / name)
    inference = load_driving_policy(str(slim), capacity=10, min_transitions=0)
    assert inference.learner is None and inference.actor is not None
    assert inference.refusal is None and "cannot be trained" in inference.no_learning
    (slim / "actor.safetensors").write_bytes(b"\x80\x04not a tensor file")  # e.g. a pickle
    broken = load_driving_policy(str(slim), capacity=10, min_transitions=0)
    assert broken.driving_actor is None and broken.refusal.startswith("refused policy")


def test_every_frame_gets_one_command_and_refusals_the_safe_one(trainable) -> None:
    sim = Stepper("s1", 0)
    frame = sim.reset()
    core = _core(trainable)
    parts = None
    for key in FRAME_TOPICS:
        assert parts is None
        parts = core.add_part(key, frame.stamp_ns, object(), 1.0)
    assert parts is not None and core.frames == 1
    command = core.command(frame.stamp_ns, frame, 1.0)
    assert command.reason is None and command.observation.shape == (LAYOUT.size,)
    assert np.all(np.abs(command.action) <= 1.0)
    refused = _core(DrivingPolicy(refusal="refused policy 'x': gone"))
    safe = refused.command(frame.stamp_ns, frame, 1.0)
    np.testing.assert_array_equal(safe.action, SAFE_COMMAND)
    assert safe.reason == "refused policy 'x': gone" and refused.safe_commands == 1
    values, error = refused.status("x")
    assert error and values["training_state"] == "refused" and values["policy_version"] == -1


def test_the_steering_filter_moves_from_the_applied_steering(trainable) -> None:
    import dataclasses

    frame = dataclasses.replace(Stepper("s1", 0).reset(),
                                cmd_applied=np.array([0.4, 0.0], dtype=np.float32))
    plain = _core(trainable).command(frame.stamp_ns, frame, 0.0).action
    smooth = _core(trainable, steering_alpha=0.3).command(frame.stamp_ns, frame, 0.0).action
    assert smooth[0] == pytest.approx(0.4 + 0.3 * (plain[0] - 0.4))
    assert smooth[1] == plain[1]
    with pytest.raises(ValueError, match=r"steering alpha 0 is not a number in \(0, 1\]"):
        _core(trainable, steering_alpha=0)


def test_a_malformed_frame_gets_the_safe_command_with_the_reason(trainable) -> None:
    import dataclasses

    frame = Stepper("s1", 0).reset()
    bad = dataclasses.replace(frame, lidar=dataclasses.replace(
        frame.lidar, ranges=np.full(3, np.nan)))
    command = _core(trainable).command(frame.stamp_ns, bad, 0.0)
    np.testing.assert_array_equal(command.action, SAFE_COMMAND)
    assert command.reason.startswith("malformed frame") and command.log


def test_each_cause_is_logged_at_most_once_a_second() -> None:
    core = _core(DrivingPolicy(refusal="r"))
    assert core.safe("malformed frame: x=1", 10.0).log     # new cause
    assert not core.safe("malformed frame: x=2", 10.5).log  # same cause, other values, soon
    assert core.safe("no policy", 10.6).log                 # another cause
    assert not core.safe("malformed frame: x=3", 10.7).log  # alternating: still throttled
    assert core.safe("malformed frame: x=4", 10.0 + LOG_REPEAT_S + 0.01).log
    assert core.safe_commands == 5 and core.last_reason == "malformed frame: x=4"


def test_watchdog_fires_once_per_silence_and_only_after_a_stream_began() -> None:
    dog = Watchdog(0.0)
    assert dog.check(10.0, 0.5, None) is None            # nothing ever arrived
    assert dog.check(10.0, 0.5, (7, ["lidar"])) == (7, "no complete frame for 0.5 s: missing "
                                                        "['lidar']")
    assert dog.check(11.0, 0.5, (7, ["lidar"])) is None  # once
    dog.frame(9, 12.0)
    assert dog.check(12.2, 0.5, None) is None            # not yet
    assert dog.check(12.6, 0.5, None) == (9, "no frame for 0.5 s: inputs stopped arriving")
    core = _core(DrivingPolicy(refusal="r"))
    core.add_part(FRAME_TOPICS[0], 5, object(), 0.0)
    stamp, command = core.check_watchdog(1.0, 0.5)
    assert stamp == 5 and "missing" in command.reason
    assert core.assembler.newest_incomplete() is None     # the stale parts are dropped


def test_step_reports_feed_the_learner_and_bad_ones_are_counted(trainable) -> None:
    core = _core(trainable)
    with pytest.raises(ValueError, match="reward"):
        core.step_report(1, {"previous_stamp_ns": "0", "reward": "nan", "terminated": "False"})
    core.drop("dropped a message on /arl/episode/step: reward 'nan'")  # what the node does
    assert core.dropped == 1 and "reward" in core.last_reason
    values, error = core.status("default")
    assert not error and values["dropped_messages"] == 1


def _filled(policy: DrivingPolicy, n: int) -> None:
    rng = np.random.default_rng(0)
    learner = policy.learner
    for _ in range(n):
        learner.add(Transition(rng.random(LAYOUT.size, dtype=np.float32),
                               rng.uniform(-1, 1, 2), rng.random(LAYOUT.size, dtype=np.float32),
                               0.5, False))


def _wait_idle(policy: DrivingPolicy) -> None:
    deadline = time.monotonic() + 120
    while policy.learner.training and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not policy.learner.training


def test_retrain_calls_too_close_together_are_refused(trainable) -> None:
    _filled(trainable, trainable.learner.min_transitions)
    core = _core(trainable)
    ok, why = core.retrain(1, 100.0, min_interval=5.0)
    assert ok, why
    _wait_idle(trainable)
    ok, why = core.retrain(1, 102.0, min_interval=5.0)
    assert not ok and "too soon" in why and "5.0 s apart" in why
    ok, why = core.retrain(1, 105.5, min_interval=5.0)
    assert ok, why
    _wait_idle(trainable)
    assert not _core(DrivingPolicy(refusal="r")).retrain(1, 0.0)[0]


def test_a_cancelled_session_rolls_back_and_swaps_nothing_in(trainable) -> None:
    learner = trainable.learner
    _filled(trainable, learner.min_transitions)
    core = _core(trainable)
    assert not core.cancel()[0]                     # nothing to cancel
    version, actor = learner.version, learner.actor
    weights = {k: v.clone() for k, v in learner.agent.critic.state_dict().items()}
    done: list[str] = []
    ok, why = core.retrain(100_000, 0.0, on_done=done.append)
    assert ok, why
    ok, why = core.cancel()
    assert ok and "rolls back" in why
    _wait_idle(trainable)
    assert learner.state == "cancelled" and "cancelled" in done[0]
    assert learner.version == version and learner.actor is actor
    for name, value in learner.agent.critic.state_dict().items():
        assert np.array_equal(value.numpy(), weights[name].numpy()), name
