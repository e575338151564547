"""`tandemarm audit`: the printed-matrix checks and the grey-box calibration are computed."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg

from tandemarm import published
from tandemarm.audit import printed_controller_checks
from tandemarm.calibrate import calibrate


@pytest.fixture(scope="module")
def checks():
    return printed_controller_checks()


@pytest.mark.heavy
def test_printed_loop_eigenvalues_independent(checks):
    # assemble A − B K_b − B K_f C from the raw printed numbers with scipy, not the module
    for v in checks["variants"]:
        Kf = published.kf_variant(v["variant"])
        Acl = published.A - published.B @ published.KB - published.B @ Kf @ published.C
        ev = scipy.linalg.eigvals(Acl)
        np.testing.assert_allclose(np.sort(ev.real), np.sort(np.real(v["eigenvalues"])),
                                   atol=1e-9)
        assert v["stable"] == bool(ev.real.max() < 0)
    by = {v["variant"]: v for v in checks["variants"]}
    # the printed reading is not Hurwitz; both candidate corrections are
    assert by["printed"]["spectral_abscissa"] > 0.5
    assert by["swap_columns_13"]["stable"] and by["swap_rows_13"]["stable"]


def test_margins_match_python_control(checks):
    v = next(v for v in checks["variants"] if v["variant"] == "swap_columns_13")
    Kf = published.kf_variant("swap_columns_13")
    Kx = published.KB + Kf @ published.C
    # loop-at-a-time, channel u_rol: break input 2 with the others closed
    i = 1
    others = [k for k in range(4) if k != i]
    # independent construction: L_i(s) from u_i to (K_x x)_i with the loop closed on the
    # other three inputs
    A_o = published.A - published.B[:, others] @ Kx[others, :]
    Li = control.ss(A_o, published.B[:, [i]], Kx[[i], :], 0.0)
    gm, pm = control.stability_margins(Li)[:2]
    m = v["margins"][i]
    assert m["pm_deg"] == pytest.approx(pm, abs=0.5)
    if np.isfinite(gm):
        assert min(abs(m["gm_upper_db"]), abs(m["gm_lower_db"])) == pytest.approx(
            abs(20 * np.log10(gm)), abs=0.5)


@pytest.mark.slow
def test_calibration_recovers_known_mixer_scales(params):
    # from mixer scales 30 % off, fitting only them to the B diagonal of eq. (19) must recover
    # the defaults, which were set to match it (tests/test_linearize.py checks that match)
    off = params.replace(**{"mixer.omega_alt": 478.7 * 1.3, "mixer.omega_pit": 41.9 * 0.7,
                            "mixer.omega_yaw": 63.9 * 1.3, "mixer.delta_rol_deg": 10.55 * 0.7})
    fit = (("mixer.omega_alt", 200.0, 1000.0), ("mixer.omega_pit", 5.0, 200.0),
           ("mixer.omega_yaw", 5.0, 500.0), ("mixer.delta_rol", np.radians(2), np.radians(40)))
    targets = (("Z_alt", "B", 2, 0), ("L_rol", "B", 3, 1), ("M_pit", "B", 4, 2),
               ("N_yaw", "B", 5, 3))
    r = calibrate(off, fit=fit, targets=targets)
    assert r.cost_fitted < 1e-10 < r.cost_initial
    np.testing.assert_allclose(r.fitted[:3], [478.7, 41.9, 63.9], rtol=3e-3)
    assert np.degrees(r.fitted[3]) == pytest.approx(10.55, rel=3e-3)
