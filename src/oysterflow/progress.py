"""Progress lines on stderr, the one channel every command reports long work on."""

from __future__ import annotations

import sys
import time


def progress(message: str) -> None:
    """One line of progress on stderr.

    Examples
    --------
    >>> progress("tiles: 169 tiles")   # doctest: +SKIP
    """
    print(message, file=sys.stderr, flush=True)


class Throttled:
    """:func:`progress`, at most one line every ``interval`` seconds (picklable, so
    that worker processes can report too)."""

    def __init__(self, interval: float = 5.0):
        self.interval, self.last = interval, 0.0

    def __call__(self, message: str) -> None:
        now = time.monotonic()
        if now - self.last > self.interval:
            self.last = now
            progress(message)
