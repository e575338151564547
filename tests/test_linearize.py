"""Hover linearisation (eqs 16–17): AD Jacobians against finite differences and structure."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tandemarm.linearize import INPUT_NAMES, STATE_NAMES, linearize_hover
from tandemarm.model.plant import Env, plant

IDX = np.array([6, 7, 8, 9, 10, 11, 3, 4, 5])


@pytest.fixture(scope="module")
def hover(params):
    return linearize_hover(params)


@pytest.fixture(scope="module")
def f_jit(params):
    return jax.jit(lambda x, u, m: plant(params, x, u, Env(jnp.zeros(3), m), "prescribed"))


SMOOTH = [2, 4, 6, 7, 8]  # w, q, φ, θ, ψ: directions in which the plant is smooth at hover
EDGEWISE = [0, 1, 3, 5]  # u, v, p, r: move the ducts edgewise, across the deflection cone


def _fd(f_jit, tr, h=1e-6, updraft=0.0):
    """Central finite differences of the reduced dynamics at the trim (optionally in a small
    vertical airflow through the ducts: body w = −updraft, the near-axial branch)."""
    x0 = jnp.asarray(tr.x).at[8].add(-updraft)
    u0 = jnp.concatenate([jnp.asarray(tr.ub), jnp.zeros(3)])
    m = jnp.asarray(tr.payload)
    A = np.zeros((9, 9))
    B = np.zeros((9, 4))
    for j, k in enumerate(IDX):
        e = jnp.zeros(18).at[k].set(h)
        A[:, j] = np.asarray(f_jit(x0 + e, u0, m) - f_jit(x0 - e, u0, m))[IDX] / (2 * h)
    for j in range(4):
        e = jnp.zeros(7).at[j].set(h)
        B[:, j] = np.asarray(f_jit(x0, u0 + e, m) - f_jit(x0, u0 - e, m))[IDX] / (2 * h)
    return A, B


def _check(model, f_jit):
    scale = np.abs(model.A).max()
    A_fd, B_fd = _fd(f_jit, model.trim)
    # smooth directions and all inputs: central differences at the trim itself
    assert np.abs(model.A[:, SMOOTH] - A_fd[:, SMOOTH]).max() < 1e-6 * scale
    assert np.abs(model.B - B_fd).max() < 1e-6 * np.abs(model.B).max()
    # edgewise directions: the deflection law of eq. (7) has no derivative at zero airspeed
    # (docs/paper-audit.md, finding 4); the hover Jacobian is the near-axial limit, i.e. the
    # derivative in a vanishing climb-wise airflow (here 1 mm/s, step 1 µm/s)
    A_ax, _ = _fd(f_jit, model.trim, h=1e-6, updraft=1e-3)
    assert np.abs(model.A[:, EDGEWISE] - A_ax[:, EDGEWISE]).max() < 1e-3 * scale
    # ... and it is not the edgewise-ray average the plain central difference gives
    assert np.abs(model.A[:, EDGEWISE] - A_fd[:, EDGEWISE]).max() > 1e-2


@pytest.mark.slow
def test_jacobians_match_finite_differences(hover, f_jit):
    _check(hover, f_jit)


@pytest.mark.slow
def test_other_posture_and_payload(params, f_jit):
    m = linearize_hover(params, np.radians([30.0, 90.0, -45.0]), 0.1)
    _check(m, f_jit)
    # an asymmetric posture couples the longitudinal and lateral axes
    assert np.abs(m.A[0:3, 3:6]).max() > 1e-3


def test_structure_at_symmetric_hover(hover, params):
    A, B = hover.A, hover.B
    g = params.env.g
    # kinematics at level hover: φ̇ = p, θ̇ = q, ψ̇ = r exactly
    np.testing.assert_allclose(A[6:9, 3:6], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(A[6:9, [0, 1, 2, 6, 7, 8]], 0.0, atol=1e-12)
    # gravity: u̇ = −g θ, v̇ = +g φ (level trim), no dependence on heading ψ
    assert A[0, 7] == pytest.approx(-g, rel=1e-9)
    assert A[1, 6] == pytest.approx(g, rel=1e-9)
    np.testing.assert_allclose(A[:, 8], 0.0, atol=1e-12)
    # the symmetric posture decouples heave and yaw from the rest
    np.testing.assert_allclose(A[2, [0, 1, 3, 4, 5, 6, 7]], 0.0, atol=1e-9)
    np.testing.assert_allclose(A[5, [0, 1, 2, 3, 4, 6, 7]], 0.0, atol=1e-9)
    # speed and heave damping are damping (negative), pitch damping too
    assert A[0, 0] < 0 and A[1, 1] < 0 and A[2, 2] < 0 and A[4, 4] < 0
    # the mixer normalisation reproduces the diagonal of eq. (19)'s B
    np.testing.assert_allclose([B[2, 0], B[3, 1], B[4, 2], B[5, 3]],
                               [-20.9312, 8.3494, 10.0876, 3.3981], rtol=2e-3)


def test_statespace_names(hover):
    sys = hover.to_statespace()
    assert sys.nstates == 9 and sys.ninputs == 4
    assert tuple(sys.state_labels) == STATE_NAMES
    assert tuple(sys.input_labels) == INPUT_NAMES
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(sys.A)),
                               np.sort_complex(hover.eigenvalues))
