"""Exogenous environment: steady wind and Dryden turbulence (MIL-F-8785C), see :mod:`.wind`."""

from tandemarm.env import wind
from tandemarm.env.wind import *  # noqa: F403 (the public names of wind, listed once there)

__all__ = list(wind.__all__)
