"""Where policies live: the default policy shipped inside the package, or a user directory."""

from __future__ import annotations

from pathlib import Path

DEFAULT_POLICY = Path(__file__).resolve().parents[1] / "default_policy"


def resolve_policy(policy: str | Path) -> Path:
    """Return the checkpoint directory for ``policy`` (``"default"`` is the shipped one).

    Raises:
        FileNotFoundError: If the directory does not exist.
    """
    path = DEFAULT_POLICY if str(policy) == "default" else Path(policy)
    if not path.is_dir():
        raise FileNotFoundError(f"policy {str(policy)!r}: no checkpoint directory at {path}")
    return path
