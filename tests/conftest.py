"""Shared fixtures: the default parameter set (paper values + documented choices)."""

from __future__ import annotations

import pytest

import tandemarm


@pytest.fixture(scope="session")
def params() -> tandemarm.Params:
    """``tandemarm.load_params()``, loaded once per session (Params is immutable)."""
    return tandemarm.load_params()
