"""tandemarm's BLAS setting: OpenBLAS's kernels pinned, so that a design is the same on every
x86-64 machine.

The structured H∞ synthesis of the inner loop (eqs 21–27, a nonsmooth multi-start local
optimisation) amplifies rounding: with every entry of the hover Jacobian moved by one unit in
the last place its gains move by 0.5–0.8 % of the largest (``benchmarks/design_sensitivity.py``),
and every flown number after it moves with them. NumPy's and SciPy's wheels carry OpenBLAS
built for many CPUs at once (``DYNAMIC_ARCH``): it picks its kernels by the CPU it finds, and
the kernels of two CPUs round differently. Measured on one AMD EPYC with AVX-512 (2 cores),
the hover trim and Jacobian (:func:`tandemarm.linearize.linearize_hover`) with OpenBLAS's
SkylakeX kernels (its own choice there) differ from those with its Haswell kernels, and the
design on one Jacobian gives γ = 1.0322503 (SkylakeX), 1.0322666 (Haswell) and 1.0322340
(Sandybridge), its K_b 0.6 % and 1.2 % of the largest gain apart (docs/simulation.md,
"Reproducibility across machines").

:func:`configure` therefore sets ``OPENBLAS_CORETYPE=Haswell`` when ``tandemarm`` is imported:
the kernels every x86-64 CPU with AVX2 and FMA (2013 on) runs, and the ones every number in
docs/ was computed with. It is left alone if the variable is set already (yours wins), if
``TANDEMARM_PIN_BLAS=0``, off x86-64 Linux, on a CPU without AVX2 or FMA (the kernels would
not run), and it cannot act once NumPy is loaded (OpenBLAS reads the variable when it loads):
import ``tandemarm`` first, as its command line does. :func:`kernel` names the kernels in
effect; the design caches are keyed by it and ``tandemarm reproduce`` writes it to its
manifest.

XLA's own code does not depend on this: the Jacobian is the same compiled for AVX-512 and
for AVX2 (``--xla_cpu_max_isa=AVX2``; it differs without FMA, ``SSE4_2``).
"""

from __future__ import annotations

import functools
import os
import platform
import sys

__all__ = ["CORETYPE", "PIN_SWITCH", "configure", "kernel", "pinned"]

#: OpenBLAS's kernels tandemarm pins (``OPENBLAS_CORETYPE``).
CORETYPE = "Haswell"

#: ``TANDEMARM_PIN_BLAS=0`` leaves OpenBLAS to pick its kernels.
PIN_SWITCH = "TANDEMARM_PIN_BLAS"

_VAR = "OPENBLAS_CORETYPE"
_NEEDS = ("avx2", "fma")  # the instructions of OpenBLAS's Haswell kernels

#: Why :func:`configure` did not pin (None: it pinned, or has not run).
_SKIPPED: str | None = None


def _cpu_flags() -> set[str] | None:
    """The CPU's feature flags from ``/proc/cpuinfo`` (Linux), or None where unreadable."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        return None
    return None


def configure(environ: dict | None = None, *, system: str | None = None,
              machine: str | None = None, flags: set[str] | None = None,
              numpy_loaded: bool | None = None) -> str | None:
    """Set ``OPENBLAS_CORETYPE`` to :data:`CORETYPE` where it can act (module docstring).

    Parameters
    ----------
    environ : dict, optional
        The environment to change (default ``os.environ``).
    system, machine, flags, numpy_loaded : optional
        ``sys.platform``, the machine's name, the CPU's flags and whether NumPy is loaded
        (default: this process's); for tests.

    Returns
    -------
    str or None
        Why the kernels were not pinned, or None if they were.
    """
    global _SKIPPED
    env = os.environ if environ is None else environ
    system = sys.platform if system is None else system
    machine = platform.machine() if machine is None else machine
    numpy_loaded = ("numpy" in sys.modules) if numpy_loaded is None else numpy_loaded
    if env.get(PIN_SWITCH, "1").strip() == "0":
        why = f"{PIN_SWITCH}=0"
    elif _VAR in env:
        why = f"{_VAR}={env[_VAR]} set already"
    elif machine.lower() not in ("x86_64", "amd64") or not system.startswith("linux"):
        why = f"not x86-64 Linux ({system}, {machine})"
    elif numpy_loaded:
        why = "NumPy was loaded before tandemarm (import tandemarm first)"
    else:
        have = _cpu_flags() if flags is None else flags
        missing = [f for f in _NEEDS if have is None or f not in have]
        why = f"the CPU lacks {', '.join(missing)}" if missing else None
    if why is None:
        env[_VAR] = CORETYPE
    if environ is None:
        _SKIPPED = why
    return why


def pinned() -> str | None:
    """None if :func:`configure` pinned the kernels in this process, else why not."""
    return _SKIPPED


@functools.cache
def kernel() -> str:
    """The BLAS libraries NumPy and SciPy load and the kernels they run, e.g. ``"openblas
    0.3.30 Haswell; openblas 0.3.31.188.0 Haswell"`` (``threadpoolctl``; each distinct one,
    sorted, ``; ``-separated; ``"unknown"`` without threadpoolctl)."""
    import numpy  # noqa: F401  (loads NumPy's BLAS)
    import scipy.linalg  # noqa: F401  (and SciPy's)

    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - a dependency of the project
        return "unknown"
    seen = {f"{i.get('internal_api', '?')} {i.get('version', '?')} {i.get('architecture', '?')}"
            for i in threadpool_info() if i.get("user_api") == "blas"}
    return "; ".join(sorted(seen)) or "none"
