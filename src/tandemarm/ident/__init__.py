"""Frequency-domain system identification (paper section 2.4, eqs. 18 and 20).

The toolkit, pure NumPy/SciPy, working on recorded signals (no JAX):

* `tandemarm.ident.excitation`: chirps, automated piecewise sweeps, filtered square waves;
* `tandemarm.ident.frf`: multi-window composite MIMO frequency responses with coherences;
* `tandemarm.ident.fit`: the CIFER cost (eq. 18) and the structured state-space fit with
  Cramér–Rao bounds and insensitivities;
* `tandemarm.ident.validate`: linear simulation and Theil's inequality coefficient (eq. 20).

Its use on the simulator (JAX):

* `tandemarm.ident.flight`: simulated closed-loop flight tests of the nonlinear plant (PID,
  injected sweeps and square waves, IMU noise), saved like flight logs;
* `tandemarm.ident.pipeline`: the whole identification (flights → FRF → fit → verification →
  ground truth), `identify`;
* `tandemarm.ident.plots`: figures like the paper's Figures 8–10 (imported on its own).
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
from tandemarm.ident.flight import (
    FlightDeparted,
    FlightRecord,
    PIDGains,
    design_pid,
    fly,
    load_record,
    save_record,
    simulate_linear_flight,
)
from tandemarm.ident.frf import (
    FrequencyResponse,
    Spectra,
    cross_spectra,
    estimate_frf,
    model_frf,
)
from tandemarm.ident.pipeline import (
    IdentConfig,
    IdentificationResult,
    analyze_records,
    identify,
    model_structure,
    secant_jacobian,
    write_summary,
)
from tandemarm.ident.validate import (
    ValidationResult,
    simulate_linear,
    theil_inequality,
    validate_time_domain,
)

__all__ = [
    "FitResult",
    "FlightDeparted",
    "FlightRecord",
    "FrequencyResponse",
    "IdentConfig",
    "IdentificationResult",
    "ModelStructure",
    "PIDGains",
    "Spectra",
    "ValidationResult",
    "analyze_records",
    "chirp",
    "cifer_cost",
    "coherence_weight",
    "cross_spectra",
    "design_pid",
    "estimate_frf",
    "filtered_square_wave",
    "fit_points",
    "fit_state_space",
    "fly",
    "identify",
    "instantaneous_frequency",
    "load_record",
    "log_bands",
    "model_cost",
    "model_frf",
    "model_structure",
    "piecewise_sweep",
    "save_record",
    "secant_jacobian",
    "simulate_linear",
    "simulate_linear_flight",
    "theil_inequality",
    "validate_time_domain",
    "write_summary",
]
