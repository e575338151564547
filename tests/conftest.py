"""Shared fixtures: the default parameter set (paper values + documented choices)."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

import tandemarm
from tandemarm.xla import enable_compilation_cache

# The tests use the persistent compilation cache as the CLI does (``$TANDEMARM_CACHE``, else
# ~/.cache/tandemarm/jax): a closed loop of a shape compiled by one test, by a `tandemarm`
# subprocess or by the other pytest-xdist worker is loaded, not compiled again, in the others
# (each Loop object is its own jit; the programs are equal). A test of the cache itself
# sets its own folder (tests/test_reproduce.py).
enable_compilation_cache()

# Property tests draw the same examples on every run (a red CI must be reproducible, and one
# that passed must stay green); HYPOTHESIS_PROFILE=explore draws fresh ones to hunt for edges.
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(scope="session")
def params() -> tandemarm.Params:
    """``tandemarm.load_params()``, loaded once per session (Params is immutable)."""
    return tandemarm.load_params()
