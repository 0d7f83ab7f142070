"""How an episode ends, and the command every part falls back to: one definition for the
simulator, the metrics, the adaptive module and the nodes."""

from __future__ import annotations

FAILURE_OUTCOMES = ("crash_vehicle", "crash_object", "out_of_road")
"""Outcomes that end an episode early, each with its terminal penalty."""
OUTCOMES = ("success", *FAILURE_OUTCOMES, "timeout")
"""Every episode outcome, in the order reports list them."""
SAFE_COMMAND = (0.0, -1.0)
"""``[steering, throttle]``: wheels straight, full brake. What the planner publishes and the
bridge applies when there is no valid command."""
