"""Hover linearisation of the nonlinear plant (paper eqs 16–17).

At a hover trim (``tandemarm.trim.hover_trim``) the Jacobians A = ∂f/∂x_b, B = ∂f/∂u_b are
computed by forward-mode automatic differentiation of the full plant (exact to round-off),
with the arm held by its position servos at the trim posture (joint mode "prescribed",
q̈ = 0), and reduced to the paper's 9 states x_b = [u v w p q r φ θ ψ] and 4 inputs
u_b = [u_alt u_rol u_pit u_yaw]. The earth position does not enter the dynamics, so dropping
it is exact; the joint states are constant under the servos.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from tandemarm.params import Params
from tandemarm.published import INPUT_NAMES, STATE_NAMES  # x_b and u_b of eq. (16)
from tandemarm.trim import Trim, hover_trim, point_jacobians

__all__ = ["INPUT_NAMES", "STATE_NAMES", "HoverModel", "linearize_hover"]

# indices of x_b in the full 18-state vector of tandemarm.model.plant
_IDX = np.array([6, 7, 8, 9, 10, 11, 3, 4, 5])


@dataclass(frozen=True)
class HoverModel:
    """Linear hover model ẋ_b = A x_b + B u_b about a trim (SI units, radians)."""

    A: np.ndarray  # (9, 9)
    B: np.ndarray  # (9, 4)
    trim: Trim

    @property
    def eigenvalues(self) -> np.ndarray:
        """Open-loop eigenvalues of A [1/s]."""
        return np.linalg.eigvals(self.A)

    def to_statespace(self):
        """The model as a ``control.StateSpace`` with named states and inputs; output = x_b."""
        import control  # lazy (heavy): python-control, kept off the CLI's start

        return control.ss(self.A, self.B, np.eye(9), np.zeros((9, 4)),
                          states=list(STATE_NAMES), inputs=list(INPUT_NAMES),
                          outputs=list(STATE_NAMES), name="tandemarm_hover")


def linearize_hover(params: Params, q: np.ndarray | None = None, payload: float = 0.0,
                    trim: Trim | None = None) -> HoverModel:
    """Jacobians of eq. (17) at the hover trim for arm posture ``q`` [rad] and ``payload`` [kg].

    Pass ``trim`` to reuse a trim already computed (its posture and payload are then used).
    """
    tr = trim if trim is not None else hover_trim(params, q, payload)
    x = jnp.asarray(tr.x)
    u = jnp.concatenate([jnp.asarray(tr.ub), jnp.zeros(3)])  # joints held: q̈ = 0
    *_, Jx, Ju = point_jacobians(params, x, u, jnp.asarray(tr.payload, dtype=float))
    Jx, Ju = np.asarray(Jx), np.asarray(Ju)
    A = Jx[np.ix_(_IDX, _IDX)]
    B = Ju[np.ix_(_IDX, np.arange(4))]
    return HoverModel(A=A, B=B, trim=tr)
