"""DAgger's core without ROS: the beta schedule, who drives a step, what is labelled, the noisy
teacher, the fit, and bad settings refused by name."""

import numpy as np
import pytest
import torch

from arl_planner.contract.config import ConfigError, from_dict
from arl_planner.rl.dagger import CorrelatedNoise, DaggerConfig, collect, fit, ignore_inputs
from arl_planner.rl.networks import Actor
from arl_planner.rl.replay_buffer import ReplayBuffer


class Line:
    """A 1-D toy: the state is a position, the teacher steers it back to 0, 20 steps an
    episode. The learner's and the teacher's actions are told apart by their throttle."""

    def __init__(self) -> None:
        self.x, self.t, self.driven = 0.0, 0, []

    def reset(self):
        self.x, self.t = 0.5, 0
        return np.array([self.x], np.float32), "line"

    def teacher(self):
        return np.array([-self.x, 1.0])

    def step(self, action):
        self.driven.append(float(action[1]))
        self.x = float(np.clip(self.x + 0.1 * action[0], -1, 1))
        self.t += 1
        return (np.array([self.x], np.float32), 1.0, False, self.t >= 20,
                {"outcome": "success" if self.t >= 20 else None})


def _collect(beta, config=None, learner=lambda obs: np.array([0.3, -1.0])):
    line = Line()
    config = config or DaggerConfig(steps_per_round=100, expert_noise=0.0)
    dataset = ReplayBuffer(1, 2, 1000, seed=0)
    episodes = collect(config, beta, reset=line.reset, step=line.step, teacher=line.teacher,
                       learner=learner, dataset=dataset, rng=np.random.default_rng(0))
    return line, dataset, episodes


def test_beta_decays_geometrically_from_the_teacher_alone():
    config = DaggerConfig(beta_decay=0.5)
    assert [config.beta(r) for r in range(4)] == [1.0, 0.5, 0.25, 0.125]
    assert DaggerConfig(beta_decay=0.0).beta(1) == 0.0


def test_the_teacher_labels_every_state_whoever_drives():
    line, dataset, episodes = _collect(beta=0.0)
    assert len(dataset) == 100 and len(episodes) == 5
    assert all(e.teacher_steps == 0 and e.outcome == "success" for e in episodes)
    assert set(line.driven) == {-1.0}  # the learner drove every step
    states, labels = dataset.state[:100, 0], dataset.action[:100]
    # ... and each label is the teacher's action for the state the learner reached.
    np.testing.assert_allclose(labels[:, 0], -states, atol=1e-6)
    np.testing.assert_array_equal(labels[:, 1], 1.0)


def test_beta_switches_whole_steps_between_teacher_and_learner():
    line, _, episodes = _collect(beta=0.5)
    share = sum(e.teacher_steps for e in episodes) / 100
    assert 0.3 < share < 0.7
    assert set(line.driven) == {-1.0, 1.0}  # switched, never blended
    assert line.driven.count(1.0) == sum(e.teacher_steps for e in episodes)


def test_the_teachers_noise_perturbs_what_it_drives_not_its_label():
    config = DaggerConfig(steps_per_round=100, expert_noise=0.2)
    line, dataset, _ = _collect(beta=1.0, config=config)
    assert np.std(line.driven) > 0.01  # the executed throttle was perturbed ...
    np.testing.assert_array_equal(dataset.action[:100, 1], 1.0)  # ... its label is clean


def test_a_round_ends_with_whole_episodes_and_long_ones_are_cut():
    config = DaggerConfig(steps_per_round=30, max_episode_steps=8, expert_noise=0.0)
    _, dataset, episodes = _collect(beta=1.0, config=config)
    assert [e.steps for e in episodes] == [8, 8, 8, 8]
    assert all(e.outcome is None for e in episodes)  # cut, not ended
    assert len(dataset) == 32


def test_correlated_noise_has_the_asked_std_and_correlation():
    noise = CorrelatedNoise(0.2, 0.9, np.random.default_rng(0))
    noise.reset()
    values = np.array([noise() for _ in range(20000)])
    assert values.std(axis=0) == pytest.approx([0.2, 0.2], rel=0.1)
    lag = np.corrcoef(values[:-1, 0], values[1:, 0])[0, 1]
    assert lag == pytest.approx(0.9, abs=0.03)


def test_fit_makes_the_learner_copy_the_teacher():
    torch.manual_seed(0)
    dataset = ReplayBuffer(1, 2, 2000, seed=0)
    states = np.random.default_rng(0).uniform(-1, 1, (2000, 1)).astype(np.float32)
    labels = np.concatenate([-0.8 * states, np.full_like(states, 0.5)], axis=1)
    dataset.add_batch(states, labels, states, np.zeros(2000), np.zeros(2000))
    actor = Actor(1, 2, 1.0, (32, 32))
    optimiser = torch.optim.Adam(actor.parameters())
    config = DaggerConfig(updates_per_round=1500, lr=3e-3)
    first = fit(actor, optimiser, dataset, DaggerConfig(updates_per_round=1),
                np.random.default_rng(1))
    last = fit(actor, optimiser, dataset, config, np.random.default_rng(1))
    assert last["steering_mse"] < 1e-3 < first["steering_mse"]
    assert last["throttle_mse"] < 1e-3
    np.testing.assert_allclose(actor.act(np.array([0.5], np.float32)), [-0.4, 0.5], atol=0.05)


@pytest.mark.parametrize(("key", "value"), [("rounds", 0), ("beta_decay", 1.5),
                                            ("expert_noise", -0.1), ("lr", 0.0),
                                            ("noise_correlation", 1.0), ("bogus", 1)])
def test_bad_settings_are_refused_by_name(key, value):
    with pytest.raises(ConfigError, match=key):
        from_dict(DaggerConfig, {key: value}, "model x: dagger")


def test_ignored_inputs_stay_unread_through_training():
    torch.manual_seed(0)
    names = ["a", "b", "c"]
    actor = Actor(3, 2, 1.0, (16,))
    ignore_inputs(actor, ("b",), names)
    dataset = ReplayBuffer(3, 2, 500, seed=0)
    states = np.random.default_rng(0).uniform(0, 1, (500, 3)).astype(np.float32)
    labels = np.stack([states[:, 1], -states[:, 1]], axis=1)  # only "b" explains the labels
    dataset.add_batch(states, labels, states, np.zeros(500), np.zeros(500))
    fit(actor, torch.optim.Adam(actor.parameters()), dataset,
        DaggerConfig(updates_per_round=200), np.random.default_rng(0))
    weight = actor.layers[0].weight.detach()
    assert torch.count_nonzero(weight[:, 1]) == 0 and torch.count_nonzero(weight[:, 0]) > 0
    moved = states.copy()
    moved[:, 1] = 1 - moved[:, 1]
    np.testing.assert_array_equal(actor.act(states), actor.act(moved))


def test_an_unknown_ignored_input_is_refused_by_name():
    with pytest.raises(ValueError, match=r"\['speeed'\] are not observation values"):
        ignore_inputs(Actor(3, 2, 1.0, (4,)), ("speeed",), ["a", "b", "speed"])


def test_a_throttle_quantile_fits_the_cautious_side_of_ambiguous_labels():
    # One state, two labels: the teacher brakes (-1) a third of the time and cruises (+1).
    dataset = ReplayBuffer(1, 2, 300, seed=0)
    states = np.zeros((300, 1), np.float32)
    labels = np.stack([np.zeros(300), np.where(np.arange(300) % 3 == 0, -1.0, 1.0)], axis=1)
    dataset.add_batch(states, labels, states, np.zeros(300), np.zeros(300))

    def fitted(quantile):
        torch.manual_seed(0)
        actor = Actor(1, 2, 1.0, (8,))
        fit(actor, torch.optim.Adam(actor.parameters()), dataset,
            DaggerConfig(updates_per_round=1500, lr=1e-2, throttle_quantile=quantile),
            np.random.default_rng(0))
        return float(actor.act(np.zeros(1, np.float32))[1])

    assert fitted(None) == pytest.approx(1 / 3, abs=0.1)  # the mean: neither brakes nor cruises
    assert fitted(0.25) < -0.5  # a quarter-quantile: brakes
