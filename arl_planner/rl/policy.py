"""Where policies live: those shipped inside the package, by name, or a user directory."""

from __future__ import annotations

from pathlib import Path

POLICIES = Path(__file__).resolve().parents[1] / "policies"
SHIPPED = ("default", "m1", "m2", "m3", "m4")
"""Names of the policies shipped in ``arl_planner/policies/``: the default policy (what the
planner loads) and the paper's four models (the best seed of each, ``docs/results.md``). A name
wins over a directory of that name in the working directory; write ``./m1`` for that."""
DEFAULT_POLICY = POLICIES / "default"


def resolve_policy(policy: str | Path) -> Path:
    """Return the checkpoint directory for ``policy``: a shipped name or a directory.

    Raises:
        FileNotFoundError: If the directory does not exist, or the name is not shipped here.
    """
    name = str(policy)
    path = POLICIES / name if name in SHIPPED else Path(policy)
    if not path.is_dir():
        if name in SHIPPED:
            present = [n for n in SHIPPED if (POLICIES / n).is_dir()]
            raise FileNotFoundError(f"policy {name!r} is not shipped in this install (at "
                                    f"{path}); shipped: {present}")
        raise FileNotFoundError(f"policy {name!r}: no checkpoint directory at {path}")
    return path
