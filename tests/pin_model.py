"""Independent Pinocchio model of the vehicle + 3-DOF arm, built by hand (no URDF).

Used as the reference for ``tests/test_multibody_pinocchio.py`` (and reusable by benchmarks).
Nothing here calls tandemarm's kinematics: only the numbers of the parameter set are read.

Conventions (match ``tandemarm.model.multibody``):

* World frame NED, gravity [0, 0, +g] in the world.
* Root: ``JointModelFreeFlyer`` whose frame is the vehicle body frame Σb at the vehicle CG,
  carrying the vehicle inertia (about the CG, in Σb). Configuration
  q_pin = [p_world (3), quaternion (x, y, z, w) of R_b] + q_arm; velocity v_pin = ν =
  [v_b, ω_b, q̇] (local frame), acceleration a_pin = ν̇.
* Arm joint i (i = 1..3) is a ``JointModelRZ`` whose frame has its z axis on the D-H axis
  z_{i−1}: joint 1 sits at SE3(Rz(base_yaw), base_offset) in Σb; joint i+1 sits at
  X_i = Trans_z(d_i) Trans_x(a_i) Rot_x(α_i) in joint i's frame. The D-H frame Σi is
  (joint i frame) ∘ X_i, so link i's inertia (given in Σi) is placed with X_i.
* The payload is a separate point inertia at the Σ3 origin appended to body 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

__all__ = ["PinArm", "build_model", "configuration", "dh_fixed", "rot_zyx"]


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-world rotation R_z(ψ) R_y(θ) R_x(φ), computed by Pinocchio (rpyToMatrix)."""
    return np.asarray(pin.rpy.rpyToMatrix(float(phi), float(theta), float(psi)))


def dh_fixed(a: float, alpha: float, d: float) -> pin.SE3:
    """Fixed part of a standard D-H transform: Trans_z(d) Trans_x(a) Rot_x(α)."""
    return pin.SE3(_rx(alpha), np.array([a, 0.0, d]))


@dataclass
class PinArm:
    """A Pinocchio model with its data and the indices the tests need."""

    model: pin.Model
    data: pin.Data
    base_id: int  # free-flyer joint index
    joint_ids: tuple[int, int, int]  # arm joints 1..3
    frame_ids: tuple[int, int, int]  # OP frames at the D-H frames Σ1..Σ3
    X: tuple[pin.SE3, pin.SE3, pin.SE3]  # Σi in joint i's frame


def build_model(p, payload: float = 0.0) -> PinArm:
    """Build the Pinocchio model of vehicle + arm for parameter set ``p`` and a payload [kg]."""
    arm = p.arm
    model = pin.Model()
    model.name = "tandemarm"
    model.gravity = pin.Motion(np.array([0.0, 0.0, float(p.env.g)]), np.zeros(3))

    base_id = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(
        base_id,
        pin.Inertia(float(p.vehicle.mass), np.zeros(3), np.asarray(p.vehicle.inertia, float)),
        pin.SE3.Identity())

    X = tuple(dh_fixed(float(arm.a[i]), float(arm.alpha[i]), float(arm.d[i])) for i in range(3))
    placement = pin.SE3(_rz(float(arm.base_yaw)), np.asarray(arm.base_offset, float))
    parent = base_id
    joint_ids, frame_ids = [], []
    for i in range(3):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        link = pin.Inertia(float(arm.link_mass[i]), np.asarray(arm.link_com[i], float),
                           np.asarray(arm.link_inertia[i], float))
        model.appendBodyToJoint(jid, link, X[i])
        frame_ids.append(model.addFrame(pin.Frame(f"sigma{i + 1}", jid, X[i],
                                                  pin.FrameType.OP_FRAME)))
        joint_ids.append(jid)
        parent, placement = jid, X[i]

    if payload:
        # point mass at the Σ3 origin, as a separate body combined with link 3 (Inertia `+`)
        point = pin.Inertia(float(payload), np.zeros(3), np.zeros((3, 3)))
        model.inertias[joint_ids[2]] = model.inertias[joint_ids[2]] + X[2].act(point)

    return PinArm(model, model.createData(), base_id, tuple(joint_ids), tuple(frame_ids), X)


def configuration(p_world: np.ndarray, R_b: np.ndarray, q_arm: np.ndarray) -> np.ndarray:
    """q_pin = [p_world, quaternion (x, y, z, w) of R_b, q_arm]."""
    quat = pin.Quaternion(np.asarray(R_b, float)).coeffs()  # x, y, z, w
    return np.concatenate([np.asarray(p_world, float), quat, np.asarray(q_arm, float)])
