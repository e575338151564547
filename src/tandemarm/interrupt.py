"""Ctrl-C at a safe point: a SIGINT that sets a flag instead of raising wherever Python is.

Python raises ``KeyboardInterrupt`` between any two bytecodes of the main thread. Inside
``concurrent.futures.wait`` that can land while it holds some of the futures' locks and not
yet the others (its lock-acquiring context manager had not finished entering, so it never
exits): cancelling the futures afterwards then waits on a lock nobody releases, and the
interrupted job hangs instead of ending. (``tests/test_interrupts.py``'s Ctrl-C of
``tandemarm reproduce`` timed out once in a full run of 715 tests and passed in six reruns;
this race is the explanation we found, not an observed trace.) :func:`deferred_sigint` takes
SIGINT for the block it guards;
the loop inside calls the function it yields, which raises ``KeyboardInterrupt`` there, at a
point of the loop's choosing.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

__all__ = ["deferred_sigint"]


@contextlib.contextmanager
def deferred_sigint() -> Iterator[Callable[[], None]]:
    """Guard a block: SIGINT only sets a flag; the yielded ``check()`` raises
    ``KeyboardInterrupt`` once it is set. Outside the main thread (where signal handlers
    cannot be set) the block runs unguarded and ``check()`` does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    hit = threading.Event()

    def check() -> None:
        if hit.is_set():
            hit.clear()
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, lambda signum, frame: hit.set())
    try:
        yield check
    finally:
        signal.signal(signal.SIGINT, previous)
        if hit.is_set():  # an interrupt the block did not check: raise it now
            raise KeyboardInterrupt
