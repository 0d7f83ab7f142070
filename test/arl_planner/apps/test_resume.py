"""Runs resume exactly: a loop stopped between episodes and rebuilt from its saved state (agent,
buffer, loop state) ends where the uninterrupted run ends, and so does `arl train` killed with
SIGKILL and started again; the scenario mixture repeats its episodes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from arl_planner.rl.checkpoint import load_agent, save_agent
from arl_planner.rl.replay_buffer import ReplayBuffer
from arl_planner.rl.td3 import TD3, TD3Config
from arl_planner.rl.training import TrainingLoop
from arl_sim_bridge.env import ArlDrivingEnv, ScenarioMixture, make_env

TINY = """
name: tiny
description: a short run on two scenarios
training: static
steps: 1500
lateral_reward: true
scenario: [straight, s1]
start_timesteps: 200
eval_freq: 500
eval_episodes: 1
scenario_overrides: {episode: {max_stall_steps: 30}}
td3: {hidden: [16, 16], batch_size: 32}
"""
STEPS = 900
SETTINGS = {"total_steps": STEPS, "start_timesteps": 150, "expl_noise": 0.1, "seed": 3}


def _parts(agent: TD3 | None = None, buffer: ReplayBuffer | None = None):
    env = make_env(["straight", "s1"], overrides={"episode": {"max_stall_steps": 30}})
    torch.manual_seed(0)
    agent = agent or TD3(59, 2, 1.0, TD3Config(hidden=(16, 16), batch_size=32))
    return env, agent, buffer or ReplayBuffer(59, 2, STEPS, seed=5)


def _weights(agent: TD3) -> list[torch.Tensor]:
    return [p.detach().clone() for m in (agent.actor, agent.critic, agent.actor_target,
                                         agent.critic_target) for p in m.parameters()]


def test_a_loop_rebuilt_from_its_state_ends_where_the_uninterrupted_one_ends(tmp_path):
    env, agent, buffer = _parts()
    whole = TrainingLoop(env, agent, buffer, **SETTINGS).run()
    want = _weights(agent)
    assert len(whole.episode_rewards) >= 4

    env, agent, buffer = _parts()
    first = TrainingLoop(env, agent, buffer, **SETTINGS)
    # Stop after the first episode that ends once training has started.
    first.run(lambda record: record.total_steps < 300)
    stopped_at = first.result.total_steps
    assert 300 <= stopped_at < STEPS
    save_agent(agent, tmp_path / "agent", metadata={"observation_layout_hash": "-",
                                             "train_avg_reward": 0.0, "steps_trained": 0})
    buffer.save(tmp_path / "buffer.safetensors")
    state = json.loads(json.dumps(first.state_dict()))
    torch.manual_seed(12345)  # whatever happens in between, the state brings it back

    agent, _ = load_agent(tmp_path / "agent", expected_layout_hash=None)
    env, agent, buffer = _parts(agent, ReplayBuffer.load(tmp_path / "buffer.safetensors"))
    second = TrainingLoop(env, agent, buffer, **SETTINGS)
    second.load_state_dict(state)
    result = second.run()
    assert result.total_steps == STEPS
    assert result.episode_rewards == whole.episode_rewards
    assert result.episode_steps == whole.episode_steps
    for got, expected in zip(_weights(agent), want, strict=True):
        assert torch.equal(got, expected)


@pytest.mark.parametrize(("change", "message"), [
    ({"total_steps": 10**9}, r"total_steps 1000000000, expected an int in \[0, 900\]"),
    ({"episode_steps": [10**6]}, "1 episode rewards, 1 episode lengths summing to 1000000"),
    ({"rng": {}}, "has no 'exploration' RNG state"),
    ({"rng": {"exploration": {"bit_generator": "MT19937"}}}, "saved exploration RNG state"),
    ({"torch_rng": None}, "lacks or mangles an entry"),
])
def test_a_bad_loop_state_is_refused_by_name(change, message):
    env, agent, buffer = _parts()
    loop = TrainingLoop(env, agent, buffer, **SETTINGS)
    valid = {"total_steps": 10, "episode_rewards": [1.0], "episode_steps": [10]}
    state = loop.state_dict() | valid | change
    if change.get("rng"):
        state["rng"] = loop.state_dict()["rng"] | change["rng"]
    with pytest.raises(ValueError, match=message):
        loop.load_state_dict(state)


def test_the_mixture_draws_scenarios_from_one_generator():
    mixture = ScenarioMixture(["straight", "s1"])
    draws = []
    for seed in (7, 7, 8):
        _, info = mixture.reset(seed=seed)
        names = [info["scenario"]] + [mixture.reset()[1]["scenario"] for _ in range(11)]
        draws.append((names, info["map_seed"]))
    assert draws[0] == draws[1] and draws[0] != draws[2]
    assert set(draws[0][0]) == {"straight", "s1"}
    _, info = mixture.reset(options={"scenario": "s1", "map_seed": 4})
    assert (info["scenario"], info["map_seed"]) == ("s1", 4)
    _, reward, *_ = mixture.step(np.zeros(2))
    assert np.isfinite(reward) and mixture.last_frame() is mixture.current.last_frame()
    with pytest.raises(ValueError, match=r"scenario 's9' is not in this mixture"):
        mixture.reset(options={"scenario": "s9"})
    with pytest.raises(ValueError, match="two or more distinct scenarios, got \\['s1', 's1'\\]"):
        ScenarioMixture(["s1", "s1"])
    assert isinstance(make_env("s1"), ArlDrivingEnv)


def _train(out: Path, model: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "arl_planner.apps.cli", "train", "--model", str(model), "--out",
         str(out), "--threads", "1", "--checkpoint-every", "0"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_arl_train_killed_and_started_again_ends_where_one_run_ends(tmp_path):
    model = tmp_path / "tiny.yaml"
    model.write_text(TINY)
    whole = _train(tmp_path / "whole", model)
    killed = _train(tmp_path / "killed", model)
    state = tmp_path / "killed" / "resume" / "state.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and killed.poll() is None:
        if state.is_file() and json.loads(state.read_text())["loop"]["total_steps"] > 400:
            break
        time.sleep(0.05)
    assert killed.poll() is None, killed.stderr.read()
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert not (tmp_path / "killed" / "summary.json").exists()
    again = _train(tmp_path / "killed", model)
    for process in (whole, again):
        assert process.wait(timeout=300) == 0, process.stderr.read()
    summaries = [json.loads((tmp_path / d / "summary.json").read_text())
                 for d in ("whole", "killed")]
    assert summaries[0]["steps_trained"] == summaries[1]["steps_trained"] == 1500
    assert summaries[0]["episodes"] == summaries[1]["episodes"]
    assert not (tmp_path / "killed" / "resume").exists()
    # The logs hold each episode once, as the uninterrupted run's do.
    logs = [(tmp_path / d / "progress.csv").read_text().splitlines() for d in ("whole", "killed")]
    assert [row.split(",")[:6] for row in logs[0]] == [row.split(",")[:6] for row in logs[1]]
    for name in ("last", "best"):
        a, _ = load_agent(tmp_path / "whole" / name, expected_layout_hash=None)
        b, _ = load_agent(tmp_path / "killed" / name, expected_layout_hash=None)
        for got, expected in zip(_weights(b), _weights(a), strict=True):
            assert torch.equal(got, expected), name
    # Training the finished run again returns its summary and trains nothing.
    done = _train(tmp_path / "killed", model)
    assert done.wait(timeout=120) == 0
    assert json.loads((tmp_path / "killed" / "summary.json").read_text()) == summaries[1]


def test_a_checkpoint_directory_is_replaced_whole_or_not_at_all(tmp_path):
    from arl_planner.apps.experiment import replace_directory

    target = tmp_path / "best"

    def write(text):
        def into(new):
            new.mkdir()
            (new / "a").write_text(text)
            if text == "boom":
                raise OSError("disk full")
            (new / "b").write_text(text)
        return into

    replace_directory(target, write("one"))
    with pytest.raises(OSError, match="disk full"):
        replace_directory(target, write("boom"))  # killed half-way: the old one stays
    assert (target / "a").read_text() == (target / "b").read_text() == "one"
    replace_directory(target, write("two"))
    assert (target / "b").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best"]  # no .new or .old left


def test_a_replacement_cut_between_its_renames_is_put_back(tmp_path, monkeypatch):
    from arl_planner.apps import experiment

    target = tmp_path / "resume"
    experiment.replace_directory(target, lambda new: (new.mkdir(), (new / "a").write_text("1")))
    renames = []

    def killed_at_the_second(src, dst):
        renames.append((src, dst))
        if len(renames) == 2:
            raise KeyboardInterrupt("killed between the renames")
        os.rename(src, dst)

    monkeypatch.setattr(experiment.os, "replace", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        experiment.replace_directory(target, lambda new: (new.mkdir(),
                                                          (new / "a").write_text("2")))
    monkeypatch.undo()
    assert not target.exists() and (tmp_path / "resume.old" / "a").read_text() == "1"
    assert experiment.recover_directory(target) and (target / "a").read_text() == "1"
    assert not experiment.recover_directory(target)  # nothing to put back now
    experiment.replace_directory(target, lambda new: (new.mkdir(), (new / "a").write_text("3")))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["resume"]


class Crash(Exception):
    """A run stopped at once (as by SIGKILL), in this process."""


def test_after_a_resume_best_only_improves(tmp_path, monkeypatch):
    # Evaluations at 500, 1000 and 1500 steps score 10, 20 and 5; the run dies right after
    # the resume state that follows the second, and goes on: best/ stays the 1000-step policy.
    from arl_planner.apps import experiment
    from arl_planner.apps.model_variants import load_model
    from arl_planner.rl import training

    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    model = load_model(path)
    scores = iter([10.0, 20.0, 5.0])
    monkeypatch.setattr(training, "evaluate_policy", lambda *_args: (next(scores), 7.0))
    save = experiment.save_resume_state

    def save_then_die(out, agent, buffer, state, metadata):
        save(out, agent, buffer, state, metadata)
        if state["best_reward"] == 20.0:
            raise Crash

    monkeypatch.setattr(experiment, "save_resume_state", save_then_die)
    out = tmp_path / "run"
    with pytest.raises(Crash):
        experiment.train_model(model, out, threads=1, checkpoint_every_s=0)
    monkeypatch.setattr(experiment, "save_resume_state", save)
    summary = experiment.train_model(model, out, threads=1, checkpoint_every_s=0)
    assert next(scores, None) is None  # all three evaluations were made, none twice
    assert summary["best_eval_reward"] == 20.0
    best = json.loads((out / "best" / "policy.json").read_text())["steps_trained"]
    last = json.loads((out / "last" / "policy.json").read_text())["steps_trained"]
    assert (best, last) == (1000, 1500)
    evaluations = (out / "evaluations.csv").read_text().splitlines()
    assert [row.split(",")[1] for row in evaluations[1:]] == ["10.0", "20.0", "5.0"]
