"""Progress for long commands: tqdm's bar on a terminal, plain periodic lines elsewhere.

A bar redraws itself with carriage returns, which a log file (``make demo > log``, a nohup
run) keeps as one ever-growing line; there :class:`PlainProgress` prints one line every
``interval`` seconds and one at the end instead.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


class PlainProgress:
    """The part of tqdm's interface the stack uses, as plain lines: ``update``, ``n``,
    ``set_postfix_str``, ``close``."""

    def __init__(self, total: int | None, *, desc: str = "", unit: str = "it",
                 initial: int = 0, file: TextIO | None = None, interval: float = 30.0) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.file, self.interval = file or sys.stderr, interval
        self.postfix = ""
        self.start = self.last = time.monotonic()
        self.closed = False

    def _line(self) -> None:
        elapsed = time.monotonic() - self.start
        of = f"/{self.total}" if self.total is not None else ""
        rate = f", {self.n / elapsed:.1f} {self.unit}/s" if elapsed > 0 else ""
        text = ", ".join(part for part in (f"{self.n}{of} {self.unit}{rate}", self.postfix)
                         if part)
        print(f"{self.desc + ': ' if self.desc else ''}{text} [{elapsed:.0f} s]",
              file=self.file, flush=True)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more; print a line if ``interval`` seconds passed since the last."""
        self.n += n
        if time.monotonic() - self.last >= self.interval:
            self.last = time.monotonic()
            self._line()

    def set_postfix_str(self, text: str) -> None:
        """Text that the next line ends with."""
        self.postfix = text

    def close(self) -> None:
        """Print the last line (once)."""
        if not self.closed:
            self.closed = True
            self._line()


def progress(total: int | None = None, *, desc: str = "", unit: str = "it", initial: int = 0,
             file: TextIO | None = None, disable: bool = False, interval: float = 30.0) -> Any:
    """A tqdm bar when ``file`` (default stderr) is a terminal, else a :class:`PlainProgress`;
    with ``disable``, a tqdm that shows nothing."""
    out = file or sys.stderr
    if disable or out.isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc or None, unit=unit, initial=initial, file=out,
                    disable=disable, dynamic_ncols=True, mininterval=1.0)
    return PlainProgress(total, desc=desc, unit=unit, initial=initial, file=out,
                         interval=interval)
