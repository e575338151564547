"""Frequency-domain system identification (paper section 2.4, eqs. 18 and 20).

Pure NumPy/SciPy, working on recorded signals (no JAX):

* `tandemarm.ident.excitation`: chirps, automated piecewise sweeps, filtered square waves;
* `tandemarm.ident.frf`: multi-window composite MIMO frequency responses with coherences;
* `tandemarm.ident.fit`: the CIFER cost (eq. 18) and the structured state-space fit with
  Cramér–Rao bounds and insensitivities;
* `tandemarm.ident.validate`: linear simulation and Theil's inequality coefficient (eq. 20).
"""

from tandemarm.ident.excitation import (
    chirp,
    filtered_square_wave,
    instantaneous_frequency,
    log_bands,
    piecewise_sweep,
)
from tandemarm.ident.fit import (
    FitResult,
    ModelStructure,
    cifer_cost,
    coherence_weight,
    fit_points,
    fit_state_space,
    model_cost,
)
from tandemarm.ident.frf import (
    FrequencyResponse,
    Spectra,
    cross_spectra,
    estimate_frf,
    model_frf,
)
from tandemarm.ident.validate import (
    ValidationResult,
    simulate_linear,
    theil_inequality,
    validate_time_domain,
)

__all__ = [
    "FitResult",
    "FrequencyResponse",
    "ModelStructure",
    "Spectra",
    "ValidationResult",
    "chirp",
    "cifer_cost",
    "coherence_weight",
    "cross_spectra",
    "estimate_frf",
    "filtered_square_wave",
    "fit_points",
    "fit_state_space",
    "instantaneous_frequency",
    "log_bands",
    "model_cost",
    "model_frf",
    "piecewise_sweep",
    "simulate_linear",
    "theil_inequality",
    "validate_time_domain",
]
