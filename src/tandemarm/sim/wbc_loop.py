"""The closed loop of tandemarm's whole-body controller (``wbc``): its blocks and wiring.

Blocks (:class:`tandemarm.sim.closed_loop.Block`), in order:

``sensor`` (x, noise → y)
    the same sensor model as the composite loop (:func:`~tandemarm.sim.closed_loop.
    sensor_block`);
``imu`` (x, imu_noise → imu)
    the accelerometer's specific force over the last sample (:func:`~tandemarm.sim.
    closed_loop.imu_block`);
``estimator`` (y, imu → xh, acc)
    IMU-aided Kalman filters (:mod:`tandemarm.control.estimator`): the estimated state and
    the measured accelerations;
``wbc`` (xh, acc, p_ref, q_ref, ee_ref, ee_mode, payload_est → u_b, tau_cmd, …)
    the controller (:mod:`tandemarm.control.wbc`), with diagnostics ``gov_dev``,
    ``alloc_short``, ``d_hat``, ``att_des``, ``q_des``;
``actuators`` (u_b, tau_cmd → omega, delta, tau, sat_*)
    the composite loop's actuator block (mixer, ranges, flags).
"""

from __future__ import annotations

import functools
from typing import Any

from tandemarm.control import estimator as est
from tandemarm.control import wbc as wbcmod
from tandemarm.sim.closed_loop import (
    SCENARIO_EXOGENOUS,
    SCENARIO_OPTIONAL,
    Block,
    Loop,
    actuator_block,
    imu_block,
    sensor_block,
)

__all__ = ["estimator_block", "wbc_block", "wbc_block_params", "wbc_loop"]


def estimator_block() -> Block:
    """``y, imu → xh, acc`` (:func:`tandemarm.control.estimator.step`). bp: the
    :class:`~tandemarm.control.estimator.EstimatorParams`."""

    def init(params, bp):
        return est.init()

    def step(params, bp, state, s):
        st, xh, acc = est.step(bp, state, s["y"], s["imu"])
        return st, {"xh": xh, "acc": acc}

    return Block("estimator", ("y", "imu"), ("xh", "acc"), init, step)


_WBC_IN = ("xh", "acc", "p_ref", "q_ref", "ee_ref", "ee_mode", "payload_est")
_WBC_OUT = ("u_b", "tau_cmd", "gov_dev", "alloc_short", "d_hat", "att_des", "q_des", "v_air",
            "psi_off", "gov_lim",
            "roll_budget")


def wbc_block() -> Block:
    """The whole-body controller (:func:`tandemarm.control.wbc.wbc_step`). bp: its
    :class:`~tandemarm.control.wbc.WbcParams`."""

    def init(params, bp):
        return wbcmod.wbc_init(bp)

    def step(params, bp, state, s):
        return wbcmod.wbc_step(bp, state, *(s[k] for k in _WBC_IN))

    return Block("wbc", _WBC_IN, _WBC_OUT, init, step)


@functools.lru_cache(maxsize=16)
def wbc_loop(ts: float = 0.01, delay: int = 0, n_sub: int | None = None) -> Loop:
    """The whole-body controller's closed loop (module docstring), cached per structure;
    the exogenous signals of every scenario loop (:data:`~tandemarm.sim.closed_loop.
    SCENARIO_EXOGENOUS`)."""
    blocks = [sensor_block(delay), imu_block(delay), estimator_block(), wbc_block(),
              actuator_block()]
    return Loop(blocks, SCENARIO_EXOGENOUS, ts=ts, n_sub=n_sub, optional=SCENARIO_OPTIONAL)


def wbc_block_params(design: wbcmod.WbcDesign) -> dict[str, Any]:
    """Block parameters of :func:`wbc_loop` from a design."""
    wp = wbcmod.wbc_params(design)
    return {"imu": {"ts": wp.ts}, "estimator": wp.ep, "wbc": wp}
