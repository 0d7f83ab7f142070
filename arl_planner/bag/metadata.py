"""What a recording was: the MCAP ``Metadata`` records of a bag (Foxglove lists them under the
file's metadata), gathered while it is recorded and read back by ``arl bag eval``.

Two records, each a map of strings (MCAP's metadata format):

- ``arl.run``: ``scenario``, ``seed`` (the bridge's, of the first episode) and ``map_seeds``
  (a JSON object, episode -> map seed), from the episode outcomes; ``policy`` (as the planner's
  status names it, or as given offline), ``policy_path`` (the checkpoint directory it resolves
  to here) and ``policy_sha256`` (of its ``actor.safetensors``, the weights that drive); the
  ``git_revision`` of the source tree that recorded; ``recorded_by`` (``arl_recorder`` or
  ``offline``).
- ``arl.policy_versions``: one entry per policy version the planner reported, the version
  number -> the sim time [ns] of the first planner status that reported it (the status is
  stamped with the sim time of the planner's last frame): when that version went live. Empty
  without a planner (an offline recording).

Nothing here needs rclpy: the values come in as the strings of the diagnostic reports.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arl_planner.rl.policy import resolve_policy

RUN_RECORD = "arl.run"
VERSIONS_RECORD = "arl.policy_versions"
WEIGHTS = "actor.safetensors"
"""The file of a checkpoint whose hash names the policy (the actor: what drives)."""


REVISION_FILE = Path(__file__).resolve().parents[1] / "REVISION"
"""``git archive`` writes the archived commit into it (``export-subst`` in .gitattributes), so a
snapshot of the tree outside git still knows its revision."""


def git_revision() -> str:
    """The source tree's git revision (short): from git, else from a ``git archive`` snapshot's
    :data:`REVISION_FILE`, else ``unknown``."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent, check=False)
        revision = out.stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        revision = ""
    if not revision:
        try:
            revision = REVISION_FILE.read_text(encoding="utf-8").strip()
        except OSError:
            revision = ""
    return revision if revision and not revision.startswith("$Format") else "unknown"


def policy_identity(policy: str) -> tuple[str, str]:
    """The checkpoint directory ``policy`` (a shipped name or a directory) resolves to here,
    and the sha256 of its actor weights; ``""`` for what cannot be found or read."""
    try:
        path = resolve_policy(policy).resolve()
    except (FileNotFoundError, OSError):
        return "", ""
    digest = hashlib.sha256()
    try:
        with (path / WEIGHTS).open("rb") as weights:
            for block in iter(lambda: weights.read(2**20), b""):
                digest.update(block)
    except OSError:
        return str(path), ""
    return str(path), digest.hexdigest()


@dataclass
class RunMetadata:
    """The metadata of one recording, filled from the messages as they are recorded.

    Attributes:
        recorded_by: ``arl_recorder`` or ``offline``.
        git_revision: Of the source tree that recorded.
        scenario: From the episode outcomes (empty before the first).
        seed: The bridge's seed (of its first episode), from the outcomes.
        map_seeds: Episode -> map seed, from the outcomes.
        policy, policy_path, policy_sha256: The policy and where it resolves to here, with
            the hash of its actor weights.
        versions: Policy version -> the sim time [ns] it went live (the stamp of the first
            planner status that reported it).
    """

    recorded_by: str
    git_revision: str = field(default_factory=git_revision)
    scenario: str = ""
    seed: str = ""
    map_seeds: dict[int, int] = field(default_factory=dict)
    policy: str = ""
    policy_path: str = ""
    policy_sha256: str = ""
    versions: dict[int, int] = field(default_factory=dict)

    def outcome(self, values: Mapping[str, Any]) -> None:
        """An episode outcome's values (the bridge's ``/arl/episode/outcome``)."""
        self.scenario = str(values.get("scenario", self.scenario))
        self.seed = self.seed or str(values.get("seed", ""))
        episode, map_seed = str(values.get("episode", "")), str(values.get("map_seed", ""))
        if episode.isdigit() and map_seed.lstrip("-").isdigit():
            self.map_seeds[int(episode)] = int(map_seed)

    def set_policy(self, policy: str) -> None:
        """The policy that drives (hashed once per name)."""
        if policy and policy != self.policy:
            self.policy = policy
            self.policy_path, self.policy_sha256 = policy_identity(policy)

    def planner_status(self, values: Mapping[str, str], stamp_ns: int) -> None:
        """A planner status's values and stamp (``/arl/planner/status``)."""
        self.set_policy(values.get("policy", ""))
        version = values.get("policy_version", "")
        if version.lstrip("-").isdigit():
            self.versions.setdefault(int(version), stamp_ns)

    def records(self) -> dict[str, dict[str, str]]:
        """The MCAP metadata records: name -> string map."""
        return {
            RUN_RECORD: {"scenario": self.scenario, "seed": self.seed,
                         "map_seeds": json.dumps({str(e): s for e, s in
                                                  sorted(self.map_seeds.items())}),
                         "policy": self.policy, "policy_path": self.policy_path,
                         "policy_sha256": self.policy_sha256,
                         "git_revision": self.git_revision, "recorded_by": self.recorded_by},
            VERSIONS_RECORD: {str(v): str(t) for v, t in sorted(self.versions.items())}}

    @classmethod
    def from_records(cls, records: Mapping[str, Mapping[str, str]]) -> RunMetadata | None:
        """The metadata of a bag's records (None when it has no ``arl.run`` record: recorded
        before these existed, or cut short before its end)."""
        run = records.get(RUN_RECORD)
        if run is None:
            return None
        try:
            seeds = {int(e): int(s) for e, s in json.loads(run.get("map_seeds") or "{}").items()}
        except (ValueError, TypeError, AttributeError):
            seeds = {}
        versions = {int(v): int(t) for v, t in records.get(VERSIONS_RECORD, {}).items()
                    if v.lstrip("-").isdigit() and t.lstrip("-").isdigit()}
        return cls(recorded_by=run.get("recorded_by", ""),
                   git_revision=run.get("git_revision", ""), scenario=run.get("scenario", ""),
                   seed=run.get("seed", ""), map_seeds=seeds, policy=run.get("policy", ""),
                   policy_path=run.get("policy_path", ""),
                   policy_sha256=run.get("policy_sha256", ""), versions=versions)

    def as_dict(self) -> dict[str, Any]:
        """For a JSON report: the fields, the versions as a list in version order."""
        return {"scenario": self.scenario, "seed": self.seed,
                "map_seeds": {str(e): s for e, s in sorted(self.map_seeds.items())},
                "policy": self.policy, "policy_path": self.policy_path,
                "policy_sha256": self.policy_sha256, "git_revision": self.git_revision,
                "recorded_by": self.recorded_by,
                "policy_versions": [{"version": v, "live_from_ns": t}
                                    for v, t in sorted(self.versions.items())]}
