"""tandemarm: a tandem ducted-fan aerial manipulator, modelled, identified, controlled, simulated.

Importing the package enables JAX's float64 mode: every computation in the
simulation loop runs in double precision (see docs/model.md). It also sets one XLA:CPU
option in ``XLA_FLAGS`` (unless you set your own): a single simulation loop is compiled as
one function, 3–6× faster per sample (:mod:`tandemarm.xla`). And, before NumPy loads, it pins
OpenBLAS's kernels (``OPENBLAS_CORETYPE=Haswell`` on x86-64 Linux, unless you set yours): the
controller designs are then the same on every such machine (:mod:`tandemarm.blas`).
"""

from tandemarm import blas  # first: NumPy's OpenBLAS reads its variable when it loads

blas.configure()

from tandemarm import xla  # noqa: E402

xla.configure()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from tandemarm.params import ParameterError, Params, load_params  # noqa: E402

__all__ = ["ParameterError", "Params", "__version__", "load_params"]
__version__ = "0.1.0"
