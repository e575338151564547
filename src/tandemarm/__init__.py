"""tandemarm: a tandem ducted-fan aerial manipulator, modelled, identified, controlled, simulated.

Importing the package enables JAX's float64 mode: every computation in the
simulation loop runs in double precision (see docs/model.md). It also sets one XLA:CPU
option in ``XLA_FLAGS`` (unless you set your own): a single simulation loop is compiled as
one function, 3–6× faster per sample (:mod:`tandemarm.xla`).
"""

from tandemarm import xla

xla.configure()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from tandemarm.params import ParameterError, Params, load_params  # noqa: E402

__all__ = ["ParameterError", "Params", "__version__", "load_params"]
__version__ = "0.1.0"
