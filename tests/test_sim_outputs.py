"""Outputs of the simulation study: Parquet/JSON files, figures, Markdown report.

Synthetic ScenarioResults (tiny arrays, no simulation) with a finite BC run and, where
asked, a diverged AC run (state growing without bound, then NaN, ``ok`` False).
"""

from __future__ import annotations

import json
import math
import sys
import warnings

import numpy as np
import pyarrow.parquet as pq
import pytest

from tandemarm.published import PAPER_CLAIMS
from tandemarm.sim import figures, io, report
from tandemarm.sim.scenarios import RunSpec, Scenario, ScenarioResult

TS = 0.05  # s
N = 160  # samples (8 s)
LIMITS = figures.ActuatorLimits(omega_min=0.0, omega_max=800.0, delta_max=math.radians(25.0),
                                torque_max=4.1)
Q0 = np.array([0.0, math.pi / 2, 0.0])


def _spec(label: str, n: int, p_ref: np.ndarray | None = None, ee: bool = False) -> RunSpec:
    q = np.zeros((n, 9))
    q[:, :3] = Q0
    q[:, 0] = 0.3 * np.sin(np.arange(n) * TS)
    ee_ref = None
    if ee:
        t = np.arange(n) * TS
        ee_ref = np.stack([np.zeros(n), 0.1 * np.sin(t), 0.39 - 0.05 * (1 - np.cos(t))], 1)
    return RunSpec(label, np.zeros((n, 4)) if p_ref is None else p_ref, q, np.zeros(n),
                   np.zeros(n), np.zeros((n, 3)), ee_ref)


def _traj(spec: RunSpec, seed: int, *, diverge: bool = False, step_axis: int | None = None,
          ac: bool = False) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = spec.p_ref.shape[0]
    t = np.arange(n) * TS
    x = np.zeros((n + 1, 18))
    x[:, 0:3] = rng.normal(0.0, 0.05, (n + 1, 3))
    x[:, 3:6] = rng.normal(0.0, 0.01, (n + 1, 3))
    x[:, 12:15] = Q0 + rng.normal(0.0, 0.01, (n + 1, 3))
    if step_axis is not None:  # first-order response to the step reference
        i_state = 5 if step_axis == 3 else step_axis
        ref = np.concatenate([spec.p_ref[:, step_axis], spec.p_ref[-1:, step_axis]])
        resp = np.zeros(n + 1)
        for k in range(1, n + 1):
            resp[k] = resp[k - 1] + (ref[k - 1] - resp[k - 1]) * TS / 0.5
        x[:, i_state] = resp
    ok = np.ones(n, dtype=bool)
    tr: dict[str, np.ndarray] = {}
    if diverge:
        k0 = n // 2
        grow = np.exp(np.clip(np.arange(n + 1) - k0, 0, None) * (690.0 / (n + 1 - k0)))
        x[:, 0:5] *= grow[:, None]
        x[-5:, :] = np.nan
        ok[-6:] = False
    tr.update(t=t, x=x, ok=ok, p_ref=spec.p_ref, q_ref=spec.q_ref, payload=spec.payload,
              payload_est=spec.payload_est, wind=spec.wind, y=x[:n] + 1e-3)
    tr["r_b"] = rng.normal(0, 0.1, (n, 4))
    tr["u_ref"] = tr["r_b"] + (rng.normal(0, 0.05, (n, 4)) if ac else 0.0)
    tr["u_b"] = rng.normal(0, 0.2, (n, 4))
    tr["tau_cmd"] = rng.normal(0, 1.0, (n, 3))
    tr["tau"] = np.clip(tr["tau_cmd"], -LIMITS.torque_max, LIMITS.torque_max)
    tr["omega"] = 450.0 + rng.normal(0, 10.0, (n, 4))
    tr["delta"] = rng.normal(0, 0.05, (n, 2))
    tr["sat_omega"] = np.zeros((n, 4))
    tr["sat_delta"] = np.zeros((n, 2))
    tr["sat_tau"] = (np.abs(tr["tau_cmd"]) >= LIMITS.torque_max).astype(float)
    tr["f_lumped"] = np.sin(t[:, None] * np.arange(1, 9)) * 0.5
    tr["f_hat"] = tr["f_lumped"] + rng.normal(0, 0.05, (n, 8)) if ac else np.zeros((n, 8))
    tr["f_arm"] = 0.8 * tr["f_lumped"]
    tr["xdot"] = np.gradient(x[:n], TS, axis=0)
    ee = x[:n, 0:3] + np.array([0.0, 0.0, 0.39])
    if spec.ee_ref is not None:
        tr["ee_ref"] = spec.ee_ref
        ee = spec.ee_ref + x[:n, 0:3]
    tr["ee"] = ee
    if diverge:
        tr["omega"][-5:] = np.inf
        tr["f_hat"][-5:] = np.nan
        tr["sat_omega"][n // 2:] = 1.0
    return tr


@pytest.fixture(scope="module")
def params():
    from tandemarm.params import load_params

    return load_params()


def _result(name: str, params, *, diverge_ac: bool = False) -> ScenarioResult:
    """A synthetic ScenarioResult of scenario ``name`` with BC and AC runs and the real
    metrics (:func:`tandemarm.sim.metrics.scenario_metrics`)."""
    from tandemarm.sim.metrics import scenario_metrics

    info: dict = {"seed": 0, "note": (1, 2)}
    if name == "1":
        specs, axes = [], []
        steps = (("x", 1.0), ("y", 1.0), ("z", -1.0), ("psi", math.radians(30.0)))
        info.update(steps=list(steps), step_time_s=1.0)  # as build_scenario writes them
        for i, (ax, amp) in enumerate(steps):
            p = np.zeros((N, 4))
            p[np.arange(N) * TS >= 1.0, i] = amp
            specs.append(_spec(f"{ax} step", N, p))
            axes.append(i)
    else:
        label = "random joints" if name == "2" else "end effector"
        specs, axes = [_spec(label, N, ee=name.startswith("3"))], [None]
    sc = Scenario(name, f"synthetic scenario {name}", N * TS, tuple(specs), info)
    traj = {}
    for j, (spec, ax) in enumerate(zip(specs, axes, strict=True)):
        traj[(spec.label, "bc")] = _traj(spec, 10 * j, step_axis=ax)
        traj[(spec.label, "ac")] = _traj(spec, 10 * j + 1, step_axis=ax, ac=True,
                                         diverge=diverge_ac)
    with np.errstate(all="ignore"):
        m = scenario_metrics(params, sc, traj, ("bc", "ac"))
    m.update(gains="ours", seed=0, noise=False, delay_samples=0, ts_s=TS)
    return ScenarioResult(sc, ("bc", "ac"), "ours", traj, m)


@pytest.fixture(scope="module")
def results(params):
    return {"1": _result("1", params), "2": _result("2", params),
            "3.1": _result("3.1", params), "3.2": _result("3.2", params, diverge_ac=True)}


def _rmse_table3(tr: dict[str, np.ndarray]) -> dict[str, float]:
    """Table 3's RMSE, computed here independently of the package."""
    n = tr["t"].shape[0]
    x = tr["x"][:n]
    e = tr["p_ref"][:, :3] - x[:, :3]
    dpsi = (tr["p_ref"][:, 3] - x[:, 5] + math.pi) % (2 * math.pi) - math.pi
    out = {k: math.sqrt(float(np.mean(e[:, i] ** 2))) for i, k in enumerate("xyz")}
    out["psi_deg"] = math.degrees(math.sqrt(float(np.mean(dpsi**2))))
    return out


# ------------------------------------------------------------------------------ io


def test_parquet_round_trip_is_exact(results, tmp_path):
    written = io.save_results(results, tmp_path)
    names = sorted(p.name for p in written)
    assert names == sorted([f"scenario_{n}.parquet" for n in results]
                           + [f"metrics_{n}.json" for n in results])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    for name, res in results.items():
        path = tmp_path / f"scenario_{name}.parquet"
        back = io.load_trajectories(path)
        assert set(back) == set(res.traj)
        for key, tr in res.traj.items():
            assert set(back[key]) == set(tr)
            for sig, a in tr.items():
                b = back[key][sig]
                assert b.dtype == a.dtype and b.shape == a.shape, (name, key, sig)
                assert np.array_equal(a, b, equal_nan=True), (name, key, sig)
        # long format, clear names and units, metadata
        table = pq.read_table(path)
        n_rows = sum(tr["t"].shape[0] + 1 for tr in res.traj.values())
        assert table.num_rows == n_rows
        for col in ("run", "controller", "t", "x_m", "psi_rad", "q1dot_rad_s",
                    "omega_fu_rad_s", "delta_rear_rad", "tau_j3_N_m", "f_hat_u_m_s2",
                    "f_lumped_phi_rad_s", "meas_z_m", "p_ref_psi_rad", "ee_x_m", "ok"):
            assert col in table.column_names, col
        assert table.schema.field("f_hat_p_rad_s2").metadata[b"unit"] == "rad/s²".encode()
        meta = io.load_metadata(path)
        assert meta["scenario"] == name and meta["gains"] == "ours"
        assert meta["info"]["note"] == [1, 2]
        # strict JSON: no NaN/Infinity tokens
        text = (tmp_path / f"metrics_{name}.json").read_text()

        def bad(tok):
            raise AssertionError(f"non-strict JSON token {tok}")

        m = json.loads(text, parse_constant=bad)
        assert m["scenario"] == name


def test_parquet_rejects_inconsistent_shapes(results, tmp_path):
    res = results["2"]
    traj = {k: dict(v) for k, v in res.traj.items()}
    traj[("random joints", "ac")]["omega"] = traj[("random joints", "ac")]["omega"][:, :3]
    bad = ScenarioResult(res.scenario, res.controllers, res.gains, traj, res.metrics)
    with pytest.raises(ValueError, match="omega"):
        io.save_results({"2": bad}, tmp_path)
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------ figures


def _is_png(path) -> bool:
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000


def test_divergence_time(results):
    tr_ok = results["3.2"].traj[("end effector", "bc")]
    tr_bad = results["3.2"].traj[("end effector", "ac")]
    assert figures.divergence_time(tr_ok) is None
    td = figures.divergence_time(tr_bad)
    assert td is not None and 0 < td < N * TS


@pytest.mark.heavy
def test_every_figure_writes_a_png_and_copes_with_divergence(results, params, tmp_path):
    pyplot_before = "matplotlib.pyplot" in sys.modules
    # AC diverged in every scenario but 3.1
    res = {"1": _result("1", params, diverge_ac=True), "2": _result("2", params, diverge_ac=True),
           "3.1": results["3.1"], "3.2": results["3.2"]}
    p = figures.plot_end_effector(res["3.1"], tmp_path / "one.png", dpi=40)
    assert p == tmp_path / "one.png" and _is_png(p)
    with pytest.raises(ValueError, match="no 'ac' run"):
        bc_only = ScenarioResult(res["2"].scenario, ("bc",), "ours",
                                 {k: v for k, v in res["2"].traj.items() if k[1] == "bc"}, {})
        figures.plot_disturbance(bc_only, tmp_path / "x.png")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow/invalid warnings from the huge values
        out = figures.write_figures(res, tmp_path / "all", limits=LIMITS, dpi=40)
    assert [p.name for p in out] == figures.figure_names(res)
    assert {"fig16_scenario_1_steps.png", "fig17_scenario_2_tracking.png",
            "fig18_scenario_2_joints.png", "fig19_scenario_2_disturbance.png",
            "fig20_scenario_3.1_end_effector.png", "fig21_scenario_3.2_end_effector.png",
            "actuators_scenario_1_psi-step.png", "actuators_scenario_3.2.png"
            } <= {p.name for p in out}
    assert all(_is_png(p) for p in out)
    if not pyplot_before:
        assert "matplotlib.pyplot" not in sys.modules


# ------------------------------------------------------------------------------ report


def test_markdown_table3_and_claims(results, params):
    md = report.render_markdown(results)
    assert isinstance(md, str) and md.endswith("\n")
    tr = results["2"].traj
    for c, row in (("bc", "| BC (ours) |"), ("ac", "| AC (ours)")):
        ours = _rmse_table3(tr[("random joints", c)])
        line = next(ln for ln in md.splitlines() if ln.startswith(row))
        for k in ("x", "y", "z", "psi_deg"):
            assert f"{ours[k]:.4f}" in line, (c, k, line)
    bc, ac = (_rmse_table3(tr[("random joints", c)]) for c in ("bc", "ac"))
    ratio_line = next(ln for ln in md.splitlines() if ln.startswith("| AC/BC (ours)"))
    assert f"{ac['y'] / bc['y']:.3f}" in ratio_line
    for c in ("bc", "ac"):  # the paper's values beside ours
        for v in PAPER_CLAIMS["table3_rmse"][c].values():
            assert f"{v:.4f}" in md
    assert "more than 40 %" in md and "40.4 %" in md
    # scenario 1 response times and the paper's; scenario 3 paper bounds
    t5 = results["1"].metrics["response_time_5pct_s"]["bc"]["x"]
    assert f"{t5:.2f}" in md and "| x (longitudinal) | +1 m |" in md
    assert "±0.01 m" in md and "0.02 m" in md
    # the diverged AC run of 3.2 is flagged, the finite ones are not
    td = figures.divergence_time(results["3.2"].traj[("end effector", "ac")])
    assert f"DIVERGED at t = {td:.2f} s" in md
    assert "| 3.1 | end effector | AC | ok |" in md
    assert "`fig20_scenario_3.1_end_effector.png`" in md
    # a given figure list is used
    assert "- `a/b.png`" in report.render_markdown({"2": results["2"]}, ["a/b.png"])


def test_markdown_without_metrics_computes_them(results):
    res = results["2"]
    bare = ScenarioResult(res.scenario, res.controllers, res.gains, res.traj, {})
    md = report.render_markdown({"2": bare})
    ours = _rmse_table3(res.traj[("random joints", "bc")])
    line = next(ln for ln in md.splitlines() if ln.startswith("| BC (ours) |"))
    assert f"{ours['y']:.4f}" in line


def test_the_metrics_kernel_warmed_in_a_thread_compiles_nothing_more(params):
    """``metrics.warm_per_sample_batch`` (run in a thread beside the loop's compilation by
    ``run_scenarios``) leaves the per-sample kernel compiled (its one shape): a batch's
    call that follows compiles nothing and loads nothing from the persistent cache (no
    compilation event at all); its outputs have the batch's shapes and are finite."""
    import threading

    import jax

    from tandemarm.sim import metrics as met
    from tandemarm.trim import hover_trim

    jax.clear_caches()  # the kernel is compiled (or loaded) by the warm-up, not before it
    b, n = 2, 37
    tr = hover_trim(params)
    exo = {"wind": np.zeros((b, n, 3)), "payload": np.zeros((b, n))}
    t = threading.Thread(target=met.warm_per_sample_batch, args=(params,))
    t.start()
    t.join()
    seen: list[float] = []

    def listen(event: str, secs: float, **_) -> None:
        if "compil" in event:  # a compilation, or a load from the persistent cache
            seen.append(event)

    rng = np.random.default_rng(0)
    x = np.repeat(np.asarray(tr.x)[None, None], n + 1, 1).repeat(b, 0)
    x[..., 6:9] += 0.1 * rng.standard_normal((b, n + 1, 3))
    sig = {"omega": np.full((b, n, 4), 500.0), "delta": np.zeros((b, n, 2)),
           "tau": np.zeros((b, n, 3)), **exo}

    class _D:
        x_trim, ub_trim = np.asarray(tr.x), np.asarray(tr.ub)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        (ee, xdot, F, M), _ = met.per_sample_batch(params, _D, x, sig)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert not seen, seen
    assert ee.shape == (b, n, 3) and xdot.shape == (b, n, 18) and F.shape == M.shape == (b, n, 3)
    assert np.all(np.isfinite(xdot)) and np.abs(xdot).max() > 0


def test_the_metrics_kernel_in_pieces_is_the_kernel_at_every_sample(params):
    """``per_sample_batch`` cuts a batch's samples into pieces of ``KERNEL_SAMPLES`` (the
    last one padded): at the samples on both sides of every cut, at the first and the last,
    its outputs are those of the plant's derivatives and the gripper position evaluated at
    that one sample (to rounding), in the batch's order."""
    import jax

    from tandemarm.sim import metrics as met
    from tandemarm.trim import hover_trim

    k = met.KERNEL_SAMPLES
    b, n = 2, k + 5  # 2 k + 10 samples: three pieces, the last padded
    tr = hover_trim(params)
    rng = np.random.default_rng(1)
    x = np.repeat(np.asarray(tr.x)[None, None], n + 1, 1).repeat(b, 0)
    x[..., 0:3] += rng.standard_normal((b, n + 1, 3))
    x[..., 3:6] += 0.1 * rng.standard_normal((b, n + 1, 3))
    x[..., 6:18] += 0.2 * rng.standard_normal((b, n + 1, 12))
    sig = {"omega": 500.0 + 50.0 * rng.standard_normal((b, n, 4)),
           "delta": 0.1 * rng.standard_normal((b, n, 2)),
           "tau": 0.1 * rng.standard_normal((b, n, 3)),
           "wind": rng.standard_normal((b, n, 3)), "payload": 0.1 * rng.random((b, n))}

    class _D:
        x_trim, ub_trim = np.asarray(tr.x), np.asarray(tr.ub)

    (ee, xdot, F, M), _ = met.per_sample_batch(params, _D, x, sig)
    one = jax.jit(lambda *a: (met._ee_world(params, a[0]), *met._derivatives(params, *a)))
    flat = [(i // n, i % n) for i in (0, k - 1, k, 2 * k - 1, 2 * k, b * n - 1)]
    for r, j in flat:
        want = one(x[r, j], *(sig[s][r, j] for s in ("omega", "delta", "tau", "wind",
                                                     "payload")))
        for got, w in zip((ee, xdot, F, M), want, strict=True):
            np.testing.assert_allclose(got[r, j], np.asarray(w), rtol=1e-12, atol=1e-12,
                                       err_msg=f"run {r}, sample {j}")


def test_work_beside_a_block_is_joined_and_its_error_raised():
    """``scenarios._beside``: the thread has finished when the block ends, and its
    exception is raised in the caller's thread then (also when the block raised)."""
    import threading
    import time

    from tandemarm.sim.scenarios import _beside

    done = threading.Event()

    def slow():
        time.sleep(0.2)
        done.set()

    with _beside(slow):
        pass
    assert done.is_set()

    def bad():
        raise ValueError("from the thread")

    with pytest.raises(ValueError, match="from the thread"), _beside(bad):
        time.sleep(0.05)
    done.clear()
    with pytest.raises(KeyError), _beside(slow):
        raise KeyError("the block's")
    assert done.is_set()
