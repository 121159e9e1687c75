"""SIGINT and SIGTERM handled as a run and a sweep handle them: the first signal asks to stop
at the next good place, a second stops at once."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator


@contextmanager
def on_interrupt(first: Callable[[int], None]) -> Iterator[None]:
    """While inside, the first SIGINT or SIGTERM calls ``first(signum)``; a second raises
    ``KeyboardInterrupt``. The previous handlers come back on leaving. Outside the main thread
    (where Python delivers no signal) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, frame):
        if fired:
            raise KeyboardInterrupt
        fired.append(signum)
        first(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
