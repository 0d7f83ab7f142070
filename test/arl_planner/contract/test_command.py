"""The one command check: what the env refuses and the bridge replaces or clamps; the steering
filter."""

import numpy as np
import pytest

from arl_planner.contract.command import (
    check_command,
    check_steering_alpha,
    preview,
    smooth_steering,
)


@pytest.mark.parametrize(("values", "usable", "problem"), [
    ([0.1, -0.2], True, None),
    ([2.0, -3.0], True, "command [2.0, -3.0] is out of range, expected values in [-1, 1]"),
    ([np.nan, 0.0], False, "command [nan, 0.0] is not finite, expected values in [-1, 1]"),
    ([0.0], False, "command [0.0] has 1 values, expected 2 ([steering, throttle])"),
])
def test_check_command(values, usable, problem):
    check = check_command(values)
    assert (check.command is not None) == usable and check.problem == problem
    if usable:
        assert np.all(np.abs(check.command) <= 1)


def test_tolerance_and_noun():
    assert check_command([1.0 + 1e-9, 0.0], tolerance=1e-6).problem is None
    assert check_command([1.1, 0.0], noun="action", tolerance=1e-6).problem.startswith(
        "action [1.1, 0.0] is out of range")


def test_a_long_command_is_previewed():
    assert preview(np.arange(8.0)) == str(np.arange(8.0).tolist())
    assert preview(np.arange(9.0)) == "[0.0, 1.0, 2.0, 3.0, ...] (9 values)"


def test_the_steering_filter_moves_alpha_of_the_way_and_keeps_the_throttle():
    command = np.array([1.0, -0.5], dtype=np.float32)
    np.testing.assert_allclose(smooth_steering(command, -0.2, 0.25), [0.1, -0.5])
    np.testing.assert_array_equal(smooth_steering(command, -0.2, 1.0), command)
    assert command.tolist() == [1.0, -0.5]  # not changed in place
    # Held, the command is reached geometrically: after k steps 1 - (1 - alpha)^k of the way.
    steering = 0.0
    for _ in range(10):
        steering = float(smooth_steering(command, steering, 0.5)[0])
    assert steering == pytest.approx(1 - 0.5 ** 10)


@pytest.mark.parametrize("alpha", [0, -0.1, 1.5, float("nan"), "0.7", True, None])
def test_a_bad_steering_alpha_is_named(alpha):
    with pytest.raises(ValueError, match=r"steering alpha .* is not a number in \(0, 1\]"):
        check_steering_alpha(alpha)
    assert check_steering_alpha(np.float32(0.5)) == 0.5
