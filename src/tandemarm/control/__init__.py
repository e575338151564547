"""Controller design and loop analysis off the simulation loop (NumPy/SciPy/python-control).

* `tandemarm.control.analysis`: exact H∞ norm, spectral abscissa, loop and disk margins.
* `tandemarm.control.hinf`: structured static H∞ synthesis of the inner loop (eqs. 21–27).

These modules do not use JAX (importing ``tandemarm`` itself still loads it).
"""

from tandemarm.control.analysis import (
    ChannelMargins,
    LoopMargins,
    disk_gain_phase,
    hinf_norm,
    loop_margins,
    sigma_max,
    spectral_abscissa,
)
from tandemarm.control.hinf import (
    HinfResult,
    Weights,
    constraint_norms,
    default_weights,
    design_paper_controller,
    full_order_gamma,
    loop_transfer,
    synthesize,
)

__all__ = [
    "ChannelMargins",
    "HinfResult",
    "LoopMargins",
    "Weights",
    "constraint_norms",
    "default_weights",
    "design_paper_controller",
    "disk_gain_phase",
    "full_order_gamma",
    "hinf_norm",
    "loop_margins",
    "loop_transfer",
    "sigma_max",
    "spectral_abscissa",
    "synthesize",
]
