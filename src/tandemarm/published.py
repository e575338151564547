"""The matrices printed in the paper, as data with provenance.

Source: Zhang et al., "Modeling and control of a tandem ducted-fan aerial manipulator"
(Complexity, 2020), file ``paper/000_0a1ed69413820760.txt``:

* eq. (19): the identified hover model ``A`` (9×9) and ``B`` (9×4),
  ``ẋ_b = A x_b + B u_b`` with ``x_b = [u v w p q r φ θ ψ]`` and
  ``u_b = [u_alt u_rol u_pit u_yaw]`` (eq. 16; the inputs are normalized, units not given);
* eq. (21): ``y_b = C x_b = [u v w r]``;
* eq. (24): the control law ``u_b = K_f e_b − K_b x_b`` with ``e_b = r_b − y_b`` (eq. 22);
* eq. (28): the printed gains ``K_b`` (4×9), ``K_f`` (4×4) and the outer PD
  ``diag(0.85 + 0.8s, 0.85 + 0.8s, 0.95 + 1.0s, 0.95 + 1.0s)`` for ``[x, y, z, ψ]``.

**The paper was retracted in 2024 for integrity problems.** Every number here is a claim
copied from the text, not a validated value. In particular, the printed ``K_b, K_f`` do not
stabilize the printed ``A, B``: ``A − B(K_b + K_f C)`` has an eigenvalue at about +0.9388.
With columns 1 and 3 of ``K_f`` swapped (``KF_SWAP_COLUMNS_13``), the loop is stable. See
``docs/paper-audit.md`` (items M1–M9) and ``printed_inner_loop_eigenvalues``.

The numbers were typed by hand from the text, checked twice against it, and checked once more
by a script that parses the LaTeX of eqs. (19) and (28).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # lazy (heavy): python-control (with SciPy's signal, ~6 s) loads where used
    import control

__all__ = [
    "INPUT_NAMES",
    "KB",
    "KF",
    "KF_SWAP_COLUMNS_13",
    "KF_SWAP_ROWS_13",
    "OUTPUT_NAMES",
    "PAPER_CLAIMS",
    "PD_AXES",
    "PD_KD",
    "PD_KP",
    "REFERENCE_NAMES",
    "STATE_NAMES",
    "A",
    "B",
    "C",
    "inner_closed_loop",
    "kf_variant",
    "pd_controller",
    "plant",
    "printed_inner_loop_eigenvalues",
]

#: State order of eq. (16)/(21): body velocities (m/s), body rates (rad/s), Euler angles (rad).
STATE_NAMES: tuple[str, ...] = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
#: Input order of eq. (16): normalized altitude, roll, pitch and yaw commands.
INPUT_NAMES: tuple[str, ...] = ("u_alt", "u_rol", "u_pit", "u_yaw")
#: Inner-loop outputs ``y_b = [u v w r]`` of eq. (21).
OUTPUT_NAMES: tuple[str, ...] = ("u", "v", "w", "r")
#: Inner-loop references ``r_b = [u_ref v_ref w_ref r_ref]`` (text after eq. 21).
REFERENCE_NAMES: tuple[str, ...] = ("u_ref", "v_ref", "w_ref", "r_ref")

# eq. (19), A: rows/columns in STATE_NAMES order.
A = np.array(
    [
        [-0.0876, 0, 0, 0, 0, 0, 0, -9.8010, 0],
        [0, -0.0876, 0, 0, 0, 0, 9.8010, 0, 0],
        [-0.1178, -0.1172, -1.0415, -0.0012, -0.0209, -0.0509, 0, 0, 0],
        [0, -0.6801, 0, 0, 0, 0, 0, 0, 0],
        [0.0940, 0, 0, 0, -1.0699, 0.0132, 0, 0, 0],
        [0, 0, 0, 0, -0.0122, 0, 0, 0, 0],
        [0, 0, 0, 1, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 1, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 1, 0, 0, 0],
    ],
    dtype=float,
)
A.setflags(write=False)

# eq. (19), B: rows in STATE_NAMES order, columns in INPUT_NAMES order.
B = np.array(
    [
        [0, 0, 0, 0],
        [0, 0, 0, 0],
        [-20.9312, 0, 0.0547, -0.0015],
        [0, 8.3494, 0, 0.0260],
        [0, -0.0025, 10.0876, -0.0281],
        [0, 0.0016, 0.1337, 3.3981],
        [0, 0, 0, 0],
        [0, 0, 0, 0],
        [0, 0, 0, 0],
    ],
    dtype=float,
)
B.setflags(write=False)

# eq. (21): y_b = [u v w r] = C x_b.
C = np.zeros((4, 9))
C[0, 0] = C[1, 1] = C[2, 2] = C[3, 5] = 1.0
C.setflags(write=False)

# eq. (28), K_b: rows in INPUT_NAMES order, columns in STATE_NAMES order.
KB = np.array(
    [
        [0.0056, 0.0055, 0.0498, 0.0012, -0.0001, 0.0006, 0.0086, -0.0040, 0.0001],
        [0.0001, -0.1648, 0.0002, 1.1658, 0.0111, 0.2514, 9.3447, -0.0118, -0.0008],
        [0.0751, -0.0001, -0.0001, 0.0237, 0.8012, 0.0328, 0.0148, 7.3617, -0.0003],
        [-0.0050, 0.0078, 0.0002, 0.1888, 0.0257, 2.6449, -0.8605, -0.5168, 0.0005],
    ],
    dtype=float,
)
KB.setflags(write=False)

# eq. (28), K_f: rows in INPUT_NAMES order, columns in error order [e_u e_v e_w e_r].
KF = np.array(
    [
        [-0.0478, 0.0009, 0.0005, -0.0019],
        [-0.0034, 0.9542, 0.0009, 0.2473],
        [0.0007, 0.0049, -0.7502, 0.0351],
        [-0.0167, -0.0700, 0.0513, 2.6541],
    ],
    dtype=float,
)
KF.setflags(write=False)

#: K_f with columns 1 and 3 (e_u, e_w) swapped: pairs u_alt with e_w and u_pit with e_u, the
#: physical pairing (audit M2). Not printed in the paper; a candidate correction.
KF_SWAP_COLUMNS_13 = KF[:, [2, 1, 0, 3]].copy()
KF_SWAP_COLUMNS_13.setflags(write=False)
#: K_f with rows 1 and 3 (u_alt, u_pit) swapped: the other candidate correction (audit M2).
KF_SWAP_ROWS_13 = KF[[2, 1, 0, 3], :].copy()
KF_SWAP_ROWS_13.setflags(write=False)

#: Outer-loop axes of the PD controllers of eq. (28).
PD_AXES: tuple[str, ...] = ("x", "y", "z", "psi")
#: Proportional gains of eq. (28), in PD_AXES order.
PD_KP = np.array([0.85, 0.85, 0.95, 0.95])
PD_KP.setflags(write=False)
#: Derivative gains of eq. (28), in PD_AXES order (a pure derivative as printed: improper).
PD_KD = np.array([0.8, 0.8, 1.0, 1.0])
PD_KD.setflags(write=False)

_KF_VARIANTS = {
    "printed": KF,
    "swap_columns_13": KF_SWAP_COLUMNS_13,
    "swap_rows_13": KF_SWAP_ROWS_13,
}


def kf_variant(name: str = "printed") -> np.ndarray:
    """Return K_f as printed (eq. 28) or one of the two candidate corrections (audit M2).

    Parameters
    ----------
    name : {"printed", "swap_columns_13", "swap_rows_13"}
        Which reading of K_f.

    Returns
    -------
    numpy.ndarray
        A read-only 4×4 array.
    """
    try:
        return _KF_VARIANTS[name]
    except KeyError:
        raise ValueError(
            f"unknown K_f variant {name!r}; choose one of {sorted(_KF_VARIANTS)}"
        ) from None


def plant(outputs: str = "y_b") -> control.StateSpace:
    """The identified hover model of eq. (19) as a named ``control.StateSpace``.

    Parameters
    ----------
    outputs : {"y_b", "x"}
        ``"y_b"``: the four outputs ``[u v w r]`` of eq. (21); ``"x"``: the full state.

    Returns
    -------
    control.StateSpace
        Inputs ``INPUT_NAMES``, states ``STATE_NAMES``.
    """
    if outputs == "y_b":
        Cout, names = C, OUTPUT_NAMES
    elif outputs == "x":
        Cout, names = np.eye(9), STATE_NAMES
    else:
        raise ValueError(f"outputs must be 'y_b' or 'x', got {outputs!r}")
    import control  # lazy (heavy): python-control, kept off the CLI's start

    return control.ss(
        A, B, Cout, np.zeros((Cout.shape[0], 4)),
        states=list(STATE_NAMES), inputs=list(INPUT_NAMES), outputs=list(names),
        name="tandem_hover_eq19",
    )


def inner_closed_loop(
    Kb: np.ndarray | None = None, Kf: np.ndarray | None = None
) -> control.StateSpace:
    """The inner loop of eqs. (21)–(24) closed with static gains: ``r_b → [y_b; u_b]``.

    With ``u_b = K_f (r_b − C x_b) − K_b x_b`` (eq. 24) the closed loop is
    ``ẋ = (A − B K_b − B K_f C) x + B K_f r_b``; this is ``A_ad, B_ad`` of eq. (29).

    Parameters
    ----------
    Kb, Kf : numpy.ndarray, optional
        4×9 and 4×4 gains; default the printed ``KB`` and ``KF`` (which do not stabilize).

    Returns
    -------
    control.StateSpace
        Inputs ``REFERENCE_NAMES``, outputs ``OUTPUT_NAMES`` followed by ``INPUT_NAMES``.
    """
    Kb = KB if Kb is None else np.asarray(Kb, dtype=float)
    Kf = KF if Kf is None else np.asarray(Kf, dtype=float)
    if Kb.shape != (4, 9) or Kf.shape != (4, 4):
        raise ValueError(f"Kb must be 4×9 and Kf 4×4, got {Kb.shape} and {Kf.shape}")
    Kx = Kb + Kf @ C
    Acl = A - B @ Kx
    Ccl = np.vstack([C, -Kx])
    Dcl = np.vstack([np.zeros((4, 4)), Kf])
    import control  # lazy (heavy): python-control, kept off the CLI's start

    return control.ss(
        Acl, B @ Kf, Ccl, Dcl,
        states=list(STATE_NAMES), inputs=list(REFERENCE_NAMES),
        outputs=list(OUTPUT_NAMES) + list(INPUT_NAMES), name="inner_loop_eq24",
    )


def printed_inner_loop_eigenvalues(variant: str = "printed") -> np.ndarray:
    """Eigenvalues of ``A − B(K_b + K_f C)`` for the printed gains (sorted by real part).

    Parameters
    ----------
    variant : str
        Which K_f reading, see `kf_variant`.

    Returns
    -------
    numpy.ndarray
        Complex eigenvalues, ascending real part.
    """
    Acl = A - B @ (KB + kf_variant(variant) @ C)
    ev = np.linalg.eigvals(Acl)
    return ev[np.argsort(ev.real, kind="stable")]


def pd_controller(tau_d: float) -> control.StateSpace:
    """The outer PD of eq. (28) with a derivative filter: ``kp + kd s / (tau_d s + 1)``.

    The printed PD is a pure derivative (improper, audit M9); the filter time constant is not
    given in the paper and must be chosen by the caller.

    Parameters
    ----------
    tau_d : float
        Derivative filter time constant in seconds, > 0.

    Returns
    -------
    control.StateSpace
        Diagonal 4×4, inputs ``e_x e_y e_z e_psi``, outputs ``u_ref v_ref w_ref r_ref``
        (as in Figure 12, after the kinematics module; no frame rotation is applied here).
    """
    if not (np.isfinite(tau_d) and tau_d > 0):
        raise ValueError(f"tau_d must be a positive number of seconds, got {tau_d!r}")
    # kp + kd s/(tau s + 1) = (kp + kd/tau) - (kd/tau^2)/(s + 1/tau)
    a = -np.eye(4) / tau_d
    b = np.eye(4)
    c = -np.diag(PD_KD) / tau_d**2
    d = np.diag(PD_KP + PD_KD / tau_d)
    import control  # lazy (heavy): python-control, kept off the CLI's start

    return control.ss(
        a, b, c, d, inputs=[f"e_{ax}" for ax in PD_AXES], outputs=list(REFERENCE_NAMES),
        name="pd_eq28",
    )


#: The paper's claims (section 4) that the generated tables put beside ours: Table 3's RMSE
#: (scenario 2), the step response times read from Figs 16–17 (scenario 1) and the gripper
#: error bounds stated for scenarios 3.1 and 3.2.
PAPER_CLAIMS: dict[str, Any] = {
    "table3_rmse": {"bc": {"x": 0.0981, "y": 0.1359, "z": 0.0759, "psi_deg": 8.8462},
                    "ac": {"x": 0.0782, "y": 0.0810, "z": 0.0750, "psi_deg": 9.0389}},
    "scenario1_response_s": {"bc": {"x": 4.0, "y": 4.0, "z": 3.0, "psi": 2.5},
                             "ac": {"x": 2.5, "y": 2.0, "z": 3.0, "psi": 2.5}},
    "scenario3_ee_error_m": {"3.1": 0.01, "3.2": 0.02},
}
