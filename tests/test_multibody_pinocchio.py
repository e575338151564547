"""Floating-base multibody dynamics (``tandemarm.model.multibody``) against Pinocchio.

The reference is an independent, hand-built Pinocchio model (``tests/pin_model.py``): free
flyer at the vehicle CG plus three revolute joints placed from the D-H table, the payload a
separate point inertia at the Σ3 origin. The world is NED with gravity [0, 0, +g].

Tolerance: every comparison asserts max|ours − pinocchio| ≤ 1e-9 · max(1, max|pinocchio|),
i.e. 1e-9 absolute on quantities of order one (mass-matrix entries, accelerations, positions
in m) and 1e-9 relative to the largest component for larger vectors (forces with gravity,
~60 N). Both codes run in float64, so the expected error is ~1e-14.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pinocchio as pin
import pytest
from pin_model import PinArm, build_model, configuration, rot_zyx

import tandemarm
from tandemarm.model import multibody as mb

TOL = 1e-9
N_STATES = 20

P = tandemarm.load_params()

_mass_matrix = jax.jit(mb.mass_matrix)
_rnea = jax.jit(mb.rnea)
_fd = jax.jit(mb.forward_dynamics)
_fd_blocks = jax.jit(functools.partial(mb.forward_dynamics, solver="blocks"))
_fd_one = jax.jit(functools.partial(mb.forward_dynamics, solver=mb.ONE_FUNCTION_SOLVER))
_fd_prescribed = jax.jit(mb.forward_dynamics_prescribed)
_end_effector = jax.jit(mb.end_effector)

# the largest error seen per test (printed with -s; kept for the report)
MAX_ERR: dict[str, float] = {}


def _check(name: str, ours, ref, tol: float = TOL) -> float:
    ours = np.asarray(ours, dtype=float)
    ref = np.asarray(ref, dtype=float)
    assert ours.shape == ref.shape, f"{name}: shape {ours.shape} vs {ref.shape}"
    err = float(np.max(np.abs(ours - ref)))
    scale = max(1.0, float(np.max(np.abs(ref))))
    key = name.split("[")[0]
    MAX_ERR[key] = max(MAX_ERR.get(key, 0.0), err)
    assert err <= tol * scale, (
        f"{name}: max |ours - pinocchio| = {err:.3e} (scale {scale:.3g}, tol {tol * scale:.1e})\n"
        f"ours = {np.array2string(ours, precision=12)}\n"
        f"pin  = {np.array2string(ref, precision=12)}")
    return err


class State:
    """One random state: pose, arm angles, ν, ν̇ and payload."""

    def __init__(self, rng: np.random.Generator, payload: float | None):
        arm = P.arm
        self.q = rng.uniform(arm.q_min, arm.q_max)
        self.euler = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(*np.deg2rad([-80, 80])),
                               rng.uniform(-np.pi, np.pi)])
        self.p_world = rng.normal(size=3)
        self.nu = rng.normal(size=9)
        self.nudot = rng.normal(size=9)
        self.payload = float(rng.uniform(0.0, P.arm.payload_max)) if payload is None else payload
        self.R_b = rot_zyx(*self.euler)  # independent of tandemarm.model.rotations
        self.g_b = self.R_b.T @ np.array([0.0, 0.0, P.env.g])
        self.q_pin = configuration(self.p_world, self.R_b, self.q)


def _states(seed: int, payload: float | None):
    rng = np.random.default_rng(seed)
    return [State(rng, payload) for _ in range(N_STATES)]


_MODELS: dict[float, PinArm] = {}


def _pin(payload: float) -> PinArm:
    if payload not in _MODELS:
        _MODELS[payload] = build_model(P, payload)
    return _MODELS[payload]


# payload cases: none, full, random in [0, 0.5] kg per state (None)
PAYLOADS = pytest.mark.parametrize("payload", [0.0, 0.5, None], ids=["empty", "max", "random"])


def test_pinocchio_model_consistency():
    """The reference model itself: masses add up and the configuration is normalised."""
    pa = _pin(0.3)
    total = sum(pa.model.inertias[j].mass for j in range(pa.model.njoints))
    assert total == pytest.approx(P.vehicle.mass + np.sum(P.arm.link_mass) + 0.3, abs=1e-12)
    s = _states(0, 0.0)[0]
    assert np.linalg.norm(s.q_pin[3:7]) == pytest.approx(1.0, abs=1e-14)
    R = pin.Quaternion(s.q_pin[6], *s.q_pin[3:6]).toRotationMatrix()
    np.testing.assert_allclose(R, s.R_b, atol=1e-14)
    # our ZYX Euler rotation equals Pinocchio's rpy convention (used to build g_b)
    from tandemarm.model.rotations import euler_to_rotation
    np.testing.assert_allclose(np.asarray(euler_to_rotation(*s.euler)), s.R_b, atol=1e-14)


@PAYLOADS
def test_mass_matrix_vs_crba(payload):
    for k, s in enumerate(_states(1, payload)):
        pa = _pin(s.payload)
        M_pin = pin.crba(pa.model, pa.data, s.q_pin)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        M = np.asarray(_mass_matrix(P, s.q, s.payload))
        _check(f"mass_matrix[{k}]", M, M_pin)
        np.testing.assert_allclose(M, M.T, atol=1e-12)


@PAYLOADS
def test_rnea_vs_pinocchio(payload):
    for k, s in enumerate(_states(2, payload)):
        pa = _pin(s.payload)
        Q_pin = pin.rnea(pa.model, pa.data, s.q_pin, s.nu, s.nudot)
        Q = _rnea(P, s.q, s.nu, s.nudot, s.g_b, s.payload)
        _check(f"rnea[{k}]", Q, Q_pin)
        # gravity-free and velocity-free parts separately (each must match on its own)
        pa.model.gravity = pin.Motion.Zero()
        try:
            h_pin = pin.nle(pa.model, pa.data, s.q_pin, s.nu)
        finally:
            pa.model.gravity = pin.Motion(np.array([0.0, 0.0, P.env.g]), np.zeros(3))
        h = _rnea(P, s.q, s.nu, np.zeros(9), np.zeros(3), s.payload)
        _check(f"coriolis[{k}]", h, h_pin)
        g_pin = pin.computeGeneralizedGravity(pa.model, pa.data, s.q_pin)
        g = _rnea(P, s.q, np.zeros(9), np.zeros(9), s.g_b, s.payload)
        _check(f"gravity[{k}]", g, g_pin)


@PAYLOADS
def test_forward_dynamics_vs_aba(payload):
    rng = np.random.default_rng(30)
    for k, s in enumerate(_states(3, payload)):
        pa = _pin(s.payload)
        Q = rng.normal(size=9) * np.array([50, 50, 50, 5, 5, 5, 2, 2, 2])
        a_pin = pin.aba(pa.model, pa.data, s.q_pin, s.nu, Q)
        a = _fd(P, s.q, s.nu, Q, s.g_b, s.payload)
        _check(f"forward_dynamics[{k}]", a, a_pin)
        # the block (Schur-complement) solver, and fenced: the single closed-loop run's
        _check(f"forward_dynamics blocks[{k}]", _fd_blocks(P, s.q, s.nu, Q, s.g_b, s.payload),
               a_pin)
        _check(f"forward_dynamics {mb.ONE_FUNCTION_SOLVER}[{k}]",
               _fd_one(P, s.q, s.nu, Q, s.g_b, s.payload), a_pin)


@PAYLOADS
def test_forward_dynamics_prescribed_vs_pinocchio(payload):
    rng = np.random.default_rng(40)
    for k, s in enumerate(_states(4, payload)):
        pa = _pin(s.payload)
        qdd = s.nudot[6:]
        W_b = rng.normal(size=6) * np.array([50, 50, 50, 5, 5, 5])
        nudot, tau = _fd_prescribed(P, s.q, s.nu, qdd, W_b, s.g_b, s.payload)
        nudot, tau = np.asarray(nudot), np.asarray(tau)
        np.testing.assert_array_equal(nudot[6:], qdd)

        # (a) partitioned solve with Pinocchio's M and h
        M = pin.crba(pa.model, pa.data, s.q_pin)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nle(pa.model, pa.data, s.q_pin, s.nu)
        a_b = np.linalg.solve(M[:6, :6], W_b - h[:6] - M[:6, 6:] @ qdd)
        tau_ref = M[6:, :6] @ a_b + M[6:, 6:] @ qdd + h[6:]
        _check(f"prescribed.base_acc[{k}]", nudot[:6], a_b)
        _check(f"prescribed.tau[{k}]", tau, tau_ref)

        # (b) Pinocchio's inverse dynamics of the result reproduces [W_b, tau]
        Q_pin = pin.rnea(pa.model, pa.data, s.q_pin, s.nu, nudot)
        _check(f"prescribed.rnea[{k}]", Q_pin, np.concatenate([W_b, tau]))

        # (c) and its forward dynamics with those torques gives back the accelerations
        a_pin = pin.aba(pa.model, pa.data, s.q_pin, s.nu, np.concatenate([W_b, tau]))
        _check(f"prescribed.aba[{k}]", nudot, a_pin)


def test_end_effector_vs_frame_placement():
    pa = _pin(0.0)
    rng = np.random.default_rng(5)
    for k in range(N_STATES):
        q = rng.uniform(P.arm.q_min, P.arm.q_max)
        q_pin = configuration(np.zeros(3), np.eye(3), q)
        pin.forwardKinematics(pa.model, pa.data, q_pin)
        pin.updateFramePlacements(pa.model, pa.data)
        o3 = (pa.data.oMi[pa.joint_ids[2]] * pa.X[2]).translation
        np.testing.assert_allclose(pa.data.oMf[pa.frame_ids[2]].translation, o3, atol=1e-15)
        _check(f"end_effector[{k}]", _end_effector(P.arm, q), o3)
        # the full chain of D-H frames Σ0..Σ3 (rotations and origins)
        kin = mb.arm_kinematics(P.arm, q)
        for i in range(3):
            oMs = pa.data.oMf[pa.frame_ids[i]]
            _check(f"arm_kinematics.R[{i + 1}]", kin.R[i + 1], oMs.rotation)
            _check(f"arm_kinematics.o[{i + 1}]", kin.o[i + 1], oMs.translation)
        # Σ0: the joint-1 frame before its rotation q1
        oM0 = pa.data.oMi[pa.base_id] * pa.model.jointPlacements[pa.joint_ids[0]]
        _check("arm_kinematics.R[0]", kin.R[0], oM0.rotation)
        _check("arm_kinematics.o[0]", kin.o[0], oM0.translation)


def test_comparison_is_discriminating():
    """A 1 mm shift of the payload point or 1 g of link-3 mass is far above the tolerance."""
    s = _states(6, 0.3)[0]
    M = np.asarray(_mass_matrix(P, s.q, 0.3))
    wrong = build_model(P, 0.3)
    wrong.model.inertias[wrong.joint_ids[2]] = wrong.model.inertias[wrong.joint_ids[2]] + \
        pin.Inertia(0.001, wrong.X[2].translation, np.zeros((3, 3)))
    M_wrong = pin.crba(wrong.model, wrong.data, s.q_pin)
    M_wrong = np.triu(M_wrong) + np.triu(M_wrong, 1).T
    assert np.max(np.abs(M - M_wrong)) > 1e4 * TOL
    with pytest.raises(AssertionError):
        _check("discriminating", M, M_wrong)
    MAX_ERR.pop("discriminating")


def teardown_module(module):
    width = max(map(len, MAX_ERR), default=0)
    for name in sorted(MAX_ERR):
        print(f"{name:<{width}}  max abs err {MAX_ERR[name]:.2e}")
