"""The one flight envelope (`tandemarm.sim.envelope`) and the modules that judge runs by it.

Hand-built trajectories that cross each bound at a known sample are the references: the
sample index is known by construction, not computed by the code under test.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from tandemarm.ident import flight
from tandemarm.sim import envelope, figures, metrics, report
from tandemarm.sim.closed_loop import LoopResult, check_result
from tandemarm.sim.envelope import HOVER_DEPARTURE, LOST_CONTROL, Envelope, trajectory_exit
from tandemarm.sim.integrate import SimulationDiverged, check_finite

N = 40  # samples
TS = 0.01  # s


def _x(n: int = N) -> np.ndarray:
    return np.zeros((n, 18))


def test_tilt_crosses_at_known_sample():
    """Roll 9.5° per sample: 85.5° at k = 9, 95° at k = 10 → exit at 10 (roll); the same with
    a negative pitch (−7° per sample: −84° at 12, −91° at 13)."""
    x = _x()
    x[:, 3] = np.radians(9.5 * np.arange(N))
    ex = LOST_CONTROL.first_exit(x)
    assert ex is not None and ex.index == 10 and ex.quantity == "tilt"
    assert ex.value == pytest.approx(95.0) and ex.bound == 90.0
    assert ex.reason == "tilt 95.0 deg > 90 deg"
    x = _x()
    x[:, 4] = -np.radians(7.0 * np.arange(N))
    ex = LOST_CONTROL.first_exit(x)
    assert (ex.index, ex.quantity) == (13, "tilt") and ex.value == pytest.approx(91.0)
    # yaw is not a tilt
    x = _x()
    x[:, 5] = np.radians(10.0 * np.arange(N))
    assert LOST_CONTROL.first_exit(x) is None


def test_distance_is_the_euclidean_norm():
    """Position (3, 4, 0)·k m: 5k m from the origin, exactly 100 m at k = 20 (not beyond) and
    105 m at 21 → exit at 21, while no single axis passes 100 m (63 and 84 m)."""
    x = _x()
    x[:, 0] = 3.0 * np.arange(N)
    x[:, 1] = 4.0 * np.arange(N)
    ex = LOST_CONTROL.first_exit(x)
    assert (ex.index, ex.quantity) == (21, "distance")
    assert ex.value == pytest.approx(105.0) and ex.reason == "distance 105.0 m > 100 m"
    assert np.all(np.abs(x[21, 0:3]) < 100.0)
    out = LOST_CONTROL.outside(x)
    assert out.shape == (N,) and not out[:21].any() and out[21:].all()


def test_nonfinite_and_loop_flag():
    """A NaN state at sample 7 → exit at 7; the loop's flag False at 5 → exit at 5; at one
    sample non-finite is named before tilt."""
    x = _x()
    x[7, 10] = np.nan
    ex = LOST_CONTROL.first_exit(x)
    assert (ex.index, ex.quantity) == (7, "non-finite") and math.isnan(ex.value)
    ok = np.ones(N, bool)
    ok[5:] = False
    assert LOST_CONTROL.first_exit(x, ok).index == 5
    assert envelope.first_nonfinite(ok) == 5 and envelope.first_nonfinite(ok, x) == 5
    assert envelope.first_nonfinite(np.ones(N, bool)) is None
    assert envelope.first_nonfinite(x=x) == 7
    x[7, 3] = np.radians(120.0)
    x[7, 10] = np.inf
    assert LOST_CONTROL.first_exit(x).quantity == "non-finite"
    x[7, 10] = 0.0
    assert LOST_CONTROL.first_exit(x).quantity == "tilt"
    with pytest.raises(ValueError, match="ok has shape"):
        envelope.nonfinite(x, ok[:-1])


def test_batch_matches_the_runs_one_by_one():
    """A batch of three: tilt at 10, distance at 26 (from a per-run origin), never; per-run
    results equal the single-run ones and the hand-known indices."""
    xs = np.zeros((3, N, 18))
    xs[0, :, 4] = np.radians(9.5 * np.arange(N))  # 95° at 10
    xs[1, :, 2] = -1000.0 - 4.0 * np.arange(N)  # 4k m from (0, 0, −1000): 104 m at k = 26
    xs[2, :, 0] = 50.0  # 50 m from the earth origin, its origin
    origins = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1000.0], [0.0, 0.0, 0.0]])
    exits = LOST_CONTROL.first_exits(xs, origin=origins)
    assert [e.index if e else None for e in exits] == [10, 26, None]
    assert [e.quantity if e else None for e in exits] == ["tilt", "distance", None]
    for i in range(3):
        assert LOST_CONTROL.first_exit(xs[i], origin=origins[i]) == exits[i]
    out = LOST_CONTROL.outside(xs, origin=origins)
    assert out.shape == (3, N) and out[1, 26:].all() and not out[2].any()
    ok = np.ones((3, N), bool)
    ok[2, 33:] = False
    assert LOST_CONTROL.first_exits(xs, ok, origins)[2].index == 33


def test_hover_departure_is_measured_from_the_trim_point():
    """The identification envelope: 45°, 20 m from the trim point (not the earth origin)."""
    trim = np.array([12.0, -3.0, -10.0])
    x = _x()
    x[:, 0:3] = trim
    x[:, 1] += 0.5 * np.arange(N)  # 0.5 m per sample: 19.5 m at 39 → inside from the trim
    assert HOVER_DEPARTURE.first_exit(x, origin=trim) is None
    # from the earth origin: |(12, k/2 − 3, −10)| > 20 where k/2 − 3 > √156 = 12.49, k ≥ 31
    ex = HOVER_DEPARTURE.first_exit(x)
    assert ex.index == 31 and ex.quantity == "distance"
    x[:, 3] = np.radians(44.0)
    assert HOVER_DEPARTURE.first_exit(x, origin=trim) is None
    x[17:, 3] = np.radians(46.0)
    ex = HOVER_DEPARTURE.first_exit(x, origin=trim)
    assert (ex.index, ex.quantity, ex.reason) == (17, "tilt", "tilt 46.0 deg > 45 deg")
    assert LOST_CONTROL.first_exit(x, origin=trim) is None  # 46° is inside the flown one
    # ident's constants are this envelope's
    assert flight.MAX_TILT == pytest.approx(math.radians(45.0))
    assert flight.MAX_DISTANCE == 20.0


def test_bad_envelopes_and_shapes_are_refused():
    for tilt, dist in ((0.0, 1.0), (181.0, 1.0), (math.nan, 1.0), (10.0, 0.0),
                       (10.0, math.inf)):
        with pytest.raises(ValueError, match=r"tilt_deg|distance_m"):
            Envelope(tilt, dist)
    with pytest.raises(ValueError, match="n_x ≥ 5"):
        LOST_CONTROL.first_exit(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="one run"):
        LOST_CONTROL.first_exit(np.zeros((2, 5, 18)))
    with pytest.raises(ValueError, match="origin"):
        LOST_CONTROL.first_exit(np.zeros((5, 18)), origin=np.zeros(2))


def _tr(x: np.ndarray, ok: np.ndarray | None = None) -> dict[str, np.ndarray]:
    n = x.shape[0] - 1
    return {"t": np.arange(n) * TS, "x": x, "ok": np.ones(n, bool) if ok is None else ok}


def test_trajectory_convention_is_the_state_at_each_sample():
    """A trajectory dict has x at t_0 … t_N (N + 1 rows) and N samples: only x[:N] counts,
    so a state beyond the bound only after the last sample is not an exit."""
    x = np.zeros((N + 1, 18))
    x[N, 3] = np.radians(100.0)
    tr = _tr(x)
    assert trajectory_exit(tr) is None
    assert metrics.lost_control(tr) is None and figures.divergence_time(tr) is None
    x[N - 3:, 3] = np.radians(100.0)  # at the samples N − 3 …
    assert trajectory_exit(tr).index == N - 3
    assert figures.divergence_index(tr) == N - 3
    assert metrics.lost_control(tr) == figures.divergence_time(tr) == pytest.approx((N - 3) * TS)
    # the loop's flag alone (the state frozen at the last finite one), and a missing x
    ok = np.ones(N, bool)
    ok[12:] = False
    tr = _tr(np.zeros((N + 1, 18)), ok)
    assert figures.divergence_index(tr) == 12
    assert metrics.lost_control(tr) == pytest.approx(12 * TS)
    assert trajectory_exit({"t": tr["t"], "ok": ok}).index == 12
    assert trajectory_exit({"t": np.zeros(0)}) is None


def test_report_reads_what_the_metrics_write():
    """run_status: the earlier of the trajectory's exit and the metrics' lost_control_at_s."""
    x = np.zeros((N + 1, 18))
    x[30:, 4] = np.radians(-95.0)
    tr = _tr(x)
    assert report.run_status(tr) == pytest.approx(30 * TS)
    lim = {"limits": {"lost_control": True, "lost_control_at_s": 0.12}}
    assert report.run_status(tr, lim) == pytest.approx(0.12)
    assert report.run_status(_tr(np.zeros((N + 1, 18))), lim) == pytest.approx(0.12)
    fine = {"limits": {"lost_control": False, "lost_control_at_s": None, "finite": False}}
    assert report.run_status(tr, fine) == pytest.approx(30 * TS)
    assert report.run_status(_tr(np.zeros((N + 1, 18))), fine) is None


def test_exported_bounds_are_the_envelopes():
    assert (metrics.LOST_ATTITUDE_DEG, metrics.LOST_DISTANCE_M) == (90.0, 100.0)
    assert figures.POSITION_BOUND_M == 100.0
    assert figures.TILT_BOUND_RAD == pytest.approx(math.pi / 2)
    assert (HOVER_DEPARTURE.tilt_deg, HOVER_DEPARTURE.distance_m) == (45.0, 20.0)


def test_integrate_and_closed_loop_raise_at_the_first_nonfinite_step():
    traj = np.arange(11.0)[:, None] * np.ones((11, 3))
    oks = np.ones(10, bool)
    oks[6:] = False
    with pytest.raises(SimulationDiverged) as info:
        check_finite(traj, oks, 0.5, ("a", "b", "c"))
    assert info.value.time == pytest.approx(3.0) and np.all(info.value.state == 6.0)
    check_finite(traj, np.ones(10, bool), 0.5)  # no error
    x = np.zeros((3, N + 1, 18))
    x[1, :, 0] = np.arange(N + 1)
    ok = np.ones((3, N), bool)
    ok[1, 9:] = False
    ok[2, 20:] = False
    res = LoopResult(t=np.arange(N) * TS, x=x, signals={}, ok=ok)
    with pytest.raises(SimulationDiverged, match="run 1 of the batch") as info:
        check_result(res, TS)
    assert info.value.run == 1 and info.value.time == pytest.approx(9 * TS)
    assert info.value.state[0] == 9.0


def test_envelope_imports_nothing_from_the_package():
    """Every layer can use it: its imports are the standard library and numpy only."""
    tree = ast.parse(Path(envelope.__file__).read_text())
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
            for a in n.names}
    mods |= {n.module.split(".")[0] for n in ast.walk(tree)
             if isinstance(n, ast.ImportFrom) and n.module}
    assert mods <= {"__future__", "math", "collections", "dataclasses", "typing", "numpy"}
