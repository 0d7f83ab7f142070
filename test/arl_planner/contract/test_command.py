"""The one command check: what the env refuses and the bridge replaces or clamps."""

import numpy as np
import pytest

from arl_planner.contract.command import check_command, preview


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
