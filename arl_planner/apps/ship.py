"""``arl ship``: make a trained checkpoint one of the shipped policies (``default``, ``m1`` ...
``m4`` in ``arl_planner/policies/``), with the mode it is deployed in and its evaluations.

The mode is written to ``policy.json``'s metadata as ``deployment``: what ``arl eval`` runs the
policy as unless told otherwise (:func:`arl_planner.apps.evaluation.deploys_adaptively`). A
shipped policy keeps what the adaptive module needs to train (networks, targets, Adam state),
never a replay buffer. The directory is replaced whole, so no file of the policy it replaces
survives beside the new one.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

from arl_planner.apps.evaluation import MODES, read_report
from arl_planner.rl.checkpoint import AGENT_FILES, POLICY_FILE, load_trainable
from arl_planner.rl.policy import POLICIES, SHIPPED

DEPLOYMENT_KEY = "deployment"
"""policy.json metadata key: the mode a shipped policy runs in by default."""


def _check_report(path: Path, mode: str) -> str:
    report = read_report(path)
    if report.get("adaptive") is not (mode == "adaptive"):
        raise ValueError(f"evaluation report {path} is of adaptive={report.get('adaptive')!r}, "
                         f"given as the {mode} evaluation")
    if report.get("steering_alpha", 1.0) != 1.0:
        raise ValueError(f"evaluation report {path} is of steering alpha "
                         f"{report['steering_alpha']!r}, expected the policy as it drives (1)")
    return json.dumps(report, indent=2) + "\n"


def ship_policy(checkpoint: str | os.PathLike[str], name: str, *, mode: str,
                reports: Mapping[str, str | os.PathLike[str]] | None = None,
                root: Path = POLICIES) -> Path:
    """Copy ``checkpoint`` to ``root/name`` as a shipped policy deployed in ``mode``.

    Args:
        checkpoint: a TD3 checkpoint directory; every file is checked as training loads it.
        name: one of the shipped names.
        mode: "static" or "adaptive".
        reports: evaluation mode -> `arl eval --json` report of this checkpoint, shipped
            beside it as ``eval_<mode>.json``.
        root: the policies directory.

    Returns:
        The shipped policy's directory.

    Raises:
        ValueError: naming a bad name, mode, report, or checkpoint file (CheckpointError).
    """
    if name not in SHIPPED:
        raise ValueError(f"policy name {name!r} is not a shipped name, expected one of "
                         f"{list(SHIPPED)}")
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is unknown, expected one of {list(MODES)}")
    source = Path(checkpoint)
    load_trainable(source)
    texts = {}
    for report_mode, path in (reports or {}).items():
        if report_mode not in MODES:
            raise ValueError(f"report mode {report_mode!r} is unknown, expected one of "
                             f"{list(MODES)}")
        texts[f"eval_{report_mode}.json"] = _check_report(Path(path), report_mode)
    policy = json.loads((source / POLICY_FILE).read_text(encoding="utf-8"))
    policy["metadata"][DEPLOYMENT_KEY] = mode
    staging, old, target = root / f".{name}.new", root / f".{name}.old", root / name
    for leftover in (staging, old):
        shutil.rmtree(leftover, ignore_errors=True)
    staging.mkdir(parents=True)
    for file in AGENT_FILES:
        if file != POLICY_FILE:
            shutil.copyfile(source / file, staging / file)
    texts[POLICY_FILE] = json.dumps(policy, indent=2) + "\n"
    for file, text in texts.items():
        (staging / file).write_text(text, encoding="utf-8")
    if target.exists():
        target.rename(old)
    staging.rename(target)
    shutil.rmtree(old, ignore_errors=True)
    return target
