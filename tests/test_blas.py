"""tandemarm.blas: OpenBLAS's kernels pinned before NumPy loads, where they can run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tandemarm import blas

HASWELL_CPU = {"sse2", "avx", "avx2", "fma"}


@pytest.mark.parametrize(("env", "system", "machine", "flags", "numpy_loaded", "why"), [
    ({}, "linux", "x86_64", HASWELL_CPU, False, None),
    ({"OPENBLAS_CORETYPE": "Zen"}, "linux", "x86_64", HASWELL_CPU, False, "set already"),
    ({"TANDEMARM_PIN_BLAS": "0"}, "linux", "x86_64", HASWELL_CPU, False,
     "TANDEMARM_PIN_BLAS=0"),
    ({}, "linux", "aarch64", HASWELL_CPU, False, "not x86-64"),
    ({}, "darwin", "x86_64", HASWELL_CPU, False, "not x86-64 Linux"),
    ({}, "linux", "x86_64", HASWELL_CPU, True, "NumPy was loaded"),
    ({}, "linux", "x86_64", {"sse2", "avx"}, False, "lacks avx2, fma"),
    ({}, "linux", "x86_64", {"sse2", "avx", "avx2"}, False, "lacks fma"),
])
def test_configure_pins_only_where_it_can_act(env, system, machine, flags, numpy_loaded, why):
    before = dict(env)
    got = blas.configure(env, system=system, machine=machine, flags=flags,
                         numpy_loaded=numpy_loaded)
    if why is None:
        assert got is None and env == {**before, "OPENBLAS_CORETYPE": blas.CORETYPE}
    else:
        assert why in got and env == before  # nothing set, nothing changed


_PROBE = ("import json, tandemarm; from tandemarm import blas; "
          "print(json.dumps([blas.pinned(), blas.kernel()]))")


def _probe(**env: str) -> tuple[str | None, str]:
    e = {k: v for k, v in os.environ.items()
         if k not in ("OPENBLAS_CORETYPE", "TANDEMARM_PIN_BLAS")} | env
    out = subprocess.run([sys.executable, "-c", _PROBE], env=e, capture_output=True,
                         text=True, check=True).stdout
    return tuple(json.loads(out.strip().splitlines()[-1]))


def test_importing_tandemarm_runs_numpy_on_the_pinned_kernels():
    """In a fresh interpreter without the variable, importing tandemarm first puts every
    OpenBLAS that NumPy and SciPy load on the Haswell kernels (on a CPU that runs them);
    with the switch off, OpenBLAS picks its own."""
    from threadpoolctl import threadpool_info

    if not any(i.get("internal_api") == "openblas" for i in threadpool_info()):
        pytest.skip("NumPy here does not use OpenBLAS")
    why, kernels = _probe()
    if why is not None:
        assert "not x86-64" in why or "lacks" in why
        pytest.skip(f"not pinned here: {why}")
    assert kernels and all(k.endswith(f" {blas.CORETYPE}") for k in kernels.split("; "))
    why_off, _ = _probe(TANDEMARM_PIN_BLAS="0")
    assert why_off == "TANDEMARM_PIN_BLAS=0"
    why_user, kernels_user = _probe(OPENBLAS_CORETYPE="Sandybridge")
    assert "set already" in why_user
    assert all(k.endswith(" Sandybridge") for k in kernels_user.split("; "))


def test_the_design_cache_is_keyed_by_the_kernels(monkeypatch):
    """A design cached under other BLAS kernels is not taken for this process's."""
    from tandemarm.control import composite
    from tandemarm.params import load_params

    p = load_params()
    args = (p, "ours", 0.01, 10, 0, {})
    here = composite._key(*args)
    monkeypatch.setattr(blas, "kernel", lambda: "openblas 0.3.30 SkylakeX")
    assert composite._key(*args) != here
