"""A small progress bar on stderr for long runs (Monte Carlo), with no dependency.

It stays silent for the first ``delay`` seconds, so quick runs print nothing. On a terminal it
redraws one line (``\\r``); elsewhere (a log file, a pipe, pytest's capture) it prints a line at
most every 10 % so logs stay readable.

Example
-------
>>> import io
>>> clock = iter([0.0, 0.5, 2.0, 3.0, 4.0]).__next__
>>> out = io.StringIO()
>>> with ProgressBar("mc albedo", stream=out, clock=clock) as bar:
...     bar(1, 4)     # at 0.5 s: still silent
...     bar(2, 4)     # at 2.0 s: shown
...     bar(4, 4)
>>> print(out.getvalue().strip())
mc albedo:  50% (2.0 s)
mc albedo: 100% (3.0 s)
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import TextIO

__all__ = ["ProgressBar"]


class ProgressBar:
    """Callable progress reporter: ``bar(done, total)`` or ``bar(fraction)``.

    Parameters
    ----------
    label : str
        Printed before the bar.
    stream : text stream, optional
        Where to draw; default ``sys.stderr`` (looked up when drawing, so capture works).
    delay : float
        Seconds of silence before the bar first appears (default 1.0).
    width : int
        Characters of the bar drawn on a terminal (default 30).
    clock : callable, optional
        Time source in seconds (default ``time.monotonic``); injectable for tests.
    enabled : bool
        False turns the bar off entirely (``--quiet``).
    """

    def __init__(
        self,
        label: str,
        *,
        stream: TextIO | None = None,
        delay: float = 1.0,
        width: int = 30,
        clock: Callable[[], float] = time.monotonic,
        enabled: bool = True,
    ) -> None:
        self.label = label
        self._stream = stream
        self.delay = delay
        self.width = width
        self._clock = clock
        self.enabled = enabled
        self._start = clock()
        self._shown = False
        self._last_decile = -1
        self._fraction = 0.0

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def _tty(self) -> bool:
        isatty = getattr(self.stream, "isatty", None)
        return bool(isatty and isatty())

    def __call__(self, done: float, total: float | None = None) -> None:
        """Report progress: ``done`` of ``total`` units, or a fraction in [0, 1] if no total."""
        if not self.enabled:
            return
        fraction = done / total if total else done
        self._fraction = min(max(float(fraction), 0.0), 1.0)
        elapsed = self._clock() - self._start
        if elapsed < self.delay and not self._shown:
            return
        if self._tty():
            filled = round(self._fraction * self.width)
            bar = "#" * filled + "." * (self.width - filled)
            self.stream.write(
                f"\r{self.label} [{bar}] {self._fraction * 100:3.0f}% {elapsed:6.1f} s"
            )
            self.stream.flush()
            self._shown = True
        else:
            decile = int(self._fraction * 10 + 1e-9)
            if decile > self._last_decile:
                self.stream.write(f"{self.label}: {self._fraction * 100:3.0f}% ({elapsed:.1f} s)\n")
                self.stream.flush()
                self._last_decile = decile
                self._shown = True

    def close(self) -> None:
        """Finish the line on a terminal (nothing is printed if the bar never appeared)."""
        if self._shown and self._tty():
            self.stream.write("\n")
            self.stream.flush()
        self._shown = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
