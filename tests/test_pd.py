"""Outer PD loop: the closed loop against an independent interconnection, and the tuning."""

from __future__ import annotations

import control
import numpy as np
import pytest

from tandemarm import published as pub
from tandemarm.control.pd import outer_closed_loop, peak_command, step_metrics, tune_pd


@pytest.fixture(scope="module")
def gains():
    Kf = pub.kf_variant("swap_columns_13")
    return pub.KB, Kf


def test_closed_loop_matches_interconnect(gains):
    Kb, Kf = gains
    kp, kd, tau = np.array([0.85, 0.85, 0.95, 0.95]), np.array([0.8, 0.8, 1.0, 1.0]), 0.05
    sys = outer_closed_loop(pub.A, pub.B, pub.C, Kb, Kf, kp, kd, tau)
    # independent build with python-control's named-signal interconnect
    n = 9
    Ap = np.zeros((12, 12))
    Ap[:n, :n] = pub.A
    Ap[n:, :3] = np.eye(3)
    Cp = np.zeros((4 + 9, 12))
    Cp[0:3, n:] = np.eye(3)
    Cp[3, 8] = 1.0
    Cp[4:, :9] = np.eye(9)
    plant = control.ss(Ap, np.vstack([pub.B, np.zeros((3, 4))]), Cp, 0,
                       inputs=[f"ub[{i}]" for i in range(4)],
                       outputs=[*[f"p[{i}]" for i in range(4)], *[f"x[{i}]" for i in range(9)]],
                       name="plant")
    s = control.tf("s")
    pd_meas = [kd[i] * s / (tau * s + 1) for i in range(4)]
    D = control.ss(control.append(*[control.ss(g) for g in pd_meas]))
    D = control.ss(D.A, D.B, D.C, D.D, inputs=[f"p[{i}]" for i in range(4)],
                   outputs=[f"d[{i}]" for i in range(4)], name="D")
    outer = control.ss([], [], [], np.hstack([np.diag(kp), -np.diag(kp), -np.eye(4)]),
                       inputs=["r[0]", "r[1]", "r[2]", "r[3]", "p[0]", "p[1]", "p[2]", "p[3]",
                               "d[0]", "d[1]", "d[2]", "d[3]"],
                       outputs=[f"rb[{i}]" for i in range(4)], name="PD")
    inner = control.ss([], [], [], np.hstack([Kf, -(Kb + Kf @ pub.C)]),
                       inputs=[*[f"rb[{i}]" for i in range(4)], *[f"x[{i}]" for i in range(9)]],
                       outputs=[f"ub[{i}]" for i in range(4)], name="K")
    cl = control.interconnect([plant, D, outer, inner], inputs=[f"r[{i}]" for i in range(4)],
                              outputs=[f"p[{i}]" for i in range(4)])
    for w in (0.1, 1.0, 5.0):
        np.testing.assert_allclose(sys[:4, :](1j * w), cl(1j * w), rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_tuned_pd_on_the_hinf_design_is_within_bounds():
    from tandemarm.control.composite import design_inner

    r = design_inner(n_starts=2)
    Kb, Kf = r.Kb, r.Kf
    printed = outer_closed_loop(pub.A, pub.B, pub.C, Kb, Kf, pub.PD_KP, pub.PD_KD)
    tuned = tune_pd(pub.A, pub.B, pub.C, Kb, Kf)
    assert np.linalg.eigvals(tuned.system.A).real.max() < 0
    u_max = np.array([0.25, 1.5, 1.5, 1.5])
    for i, a in enumerate(("x", "y", "z", "psi")):
        m = tuned.metrics[a]
        assert m.overshoot_pct <= 2.5
        assert m.steady_state_error < 1e-3
        assert np.all(peak_command(tuned.system, i) <= u_max * 1.05)
        # better ITAE than the printed gains (which it starts from)
        assert m.itae <= step_metrics(printed, i).itae + 1e-9


@pytest.mark.parametrize("axis", [0, 1, 2, 3])
def test_block_step_recursion_matches_python_control(gains, axis):
    """The blocked step recursion of the tuning against control.step_response (sequential
    matrix-exponential recursion), all eight outputs, and the metrics built on it."""
    from tandemarm.control.pd import _step_response

    Kb, Kf = gains
    sys = outer_closed_loop(pub.A, pub.B, pub.C, Kb, Kf, [1.4, 1.1, 1.3, 1.3],
                            [0.4, 0.3, 0.0, 0.0])
    for n in (2, 33, 34, 1501):  # shorter than, equal to and beyond one block
        t = np.linspace(0.0, 15.0, n)
        ref = np.asarray(control.step_response(sys, T=t, input=axis).outputs).reshape(8, -1)
        y = _step_response(sys.A, sys.B, sys.C, sys.D, axis, t)
        np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    m = step_metrics(sys, axis, 15.0, 1501)
    e = 1.0 - ref[axis]
    assert m.itae == pytest.approx(np.trapezoid(t * np.abs(e), t), rel=1e-10)
    np.testing.assert_allclose(peak_command(sys, axis), np.abs(ref[4:8]).max(axis=1),
                               rtol=1e-12)
