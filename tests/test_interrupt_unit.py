"""tandemarm.interrupt.deferred_sigint: SIGINT inside the block raises only at check()."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tandemarm.interrupt import deferred_sigint


def _sigint_self() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)  # let the handler run


def test_sigint_waits_for_check_and_the_handler_is_restored():
    before = signal.getsignal(signal.SIGINT)
    reached = False
    with pytest.raises(KeyboardInterrupt), deferred_sigint() as check:
        check()  # nothing yet
        _sigint_self()
        reached = True  # the signal did not raise here
        check()
    assert reached
    assert signal.getsignal(signal.SIGINT) is before


def test_an_unchecked_sigint_is_raised_at_the_end():
    with pytest.raises(KeyboardInterrupt), deferred_sigint():
        _sigint_self()
    with deferred_sigint() as check:  # and a new block starts clean
        check()
