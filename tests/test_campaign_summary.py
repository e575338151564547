"""Campaign summaries (issue 17): statistics, intervals and figures of synthetic campaigns
whose distributions are known, checked against NumPy, SciPy and asymptotic formulas."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats

import tandemarm.campaign.summary as summary_mod
from tandemarm.campaign.schema import METRICS, SEED_COLUMNS
from tandemarm.campaign.summary import SummaryError, load_rows, mission_metrics, summarize
from tandemarm.files import jsonable

GUST = ["none", "light", "moderate"]
UNCERTAIN = {
    "vehicle.mass": {"dist": "uniform", "relative": True, "low": -0.1, "high": 0.1},
    "duct.k_duct": {"dist": "uniform", "relative": True, "low": -0.2, "high": 0.2},
    "gust": {"dist": "choice", "values": GUST},
}


def _rows(controller: str, n: int, seed: int, *, start: int = 0, mission: str = "2",
          primary=None) -> dict[str, list]:
    """``n`` rows of mission 2: rmse_y_m (the primary metric) = 0.4 + 3 × draw.vehicle.mass
    + N(0, 0.005²) m, independent of the other draws; the other metrics lognormal."""
    rng = np.random.default_rng(seed)
    mass = rng.uniform(-0.1, 0.1, n)
    gust = rng.integers(0, len(GUST), n)
    cols: dict[str, list] = {
        "controller": [controller] * n,
        "index": list(range(start, start + n)),
        "draw.vehicle.mass": mass.tolist(),
        "draw.duct.k_duct": rng.uniform(-0.2, 0.2, n).tolist(),
        "draw.gust": [GUST[g] for g in gust],
    }
    for s in SEED_COLUMNS:
        cols[s] = rng.integers(0, 2**31, n).tolist()
    defined = {m.name for m in mission_metrics(mission)}
    for m in METRICS:
        cols[m.name] = (rng.lognormal(-3.0, 1.0, n) if m.name in defined
                        else np.full(n, np.nan)).tolist()
    y = 0.4 + 3.0 * mass + rng.normal(0.0, 0.005, n) if primary is None else primary(mass, gust)
    cols["rmse_y_m"] = np.asarray(y, dtype=float).tolist()
    cols |= {"lost": [False] * n, "lost_at_s": [math.nan] * n, "diverged": [False] * n,
             "diverged_at_s": [math.nan] * n, "error": [""] * n, "traj_file": [""] * n}
    return cols


def _cat(*parts: dict[str, list]) -> dict[str, list]:
    return {k: [v for p in parts for v in p[k]] for k in parts[0]}


def _campaign(d: Path, rows: dict[str, list] | None, *, runs: int, controllers=("bc", "ac"),
              uncertain=UNCERTAIN, mission: str = "2", parts=None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    source = {"campaign": {"mission": mission, "controllers": list(controllers), "runs": runs,
                           "seed": 0}}
    if uncertain:
        source["uncertain"] = uncertain
    (d / "campaign.json").write_text(json.dumps({"digest": "ab" * 32, "source": source,
                                                 "batch_size": 16}))
    if rows is not None:
        pq.write_table(pa.table(rows), d / "runs.parquet")
    for i, part in enumerate(parts or ()):
        (d / "parts").mkdir(exist_ok=True)
        pq.write_table(pa.table(part), d / "parts" / f"part-{i}.parquet")
    return d


def _flown(rows: dict[str, list], controller: str, name: str) -> np.ndarray:
    c, e = np.array(rows["controller"]), np.array(rows["error"])
    x = np.array(rows[name], dtype=float)[(c == controller) & (e == "")]
    return x[~np.isnan(x)]


def test_statistics_against_numpy_and_errored_rows_left_out(tmp_path):
    rows = _cat(_rows("bc", 200, 1), _rows("ac", 200, 2))
    # bc: 12 rows could not be flown (their metrics absurd), 7 lost control (kept)
    for i in range(12):
        rows["error"][i] = "no hover trim" if i < 9 else "bad draw"
        rows["rmse_y_m"][i] = rows["rmse_x_m"][i] = 1e6
    for i in range(20, 27):
        rows["lost"][i] = True
        rows["lost_at_s"][i] = 3.0
        rows["rmse_x_m"][i] = 50.0 + i  # the worst runs of bc are lost ones
    rows["diverged"][30] = True
    s = summarize(_campaign(tmp_path / "c", rows, runs=200), figures=False)
    t = s.tables
    assert t["complete"] and t["rows"] == 400 and t["expected"] == 400
    # the mission's metrics only: scenario 2 defines no gripper error nor step times
    assert set(t["metrics"]) == {"rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_psi_deg",
                                 "sat_rotor_s", "sat_vane_s", "sat_joint_s",
                                 "attitude_max_deg", "gust_side_max_m_s", "gust_side_rms_m_s",
                                 "governor_share"}
    bc = t["controllers"]["bc"]
    assert (bc["rows"], bc["flown"], bc["errored"], bc["lost"], bc["diverged"]) == (
        200, 188, 12, 7, 1)
    assert bc["errors"] == {"no hover trim": 9, "bad draw": 3}
    assert t["controllers"]["ac"]["errored"] == 0
    for c in ("bc", "ac"):
        for name in t["metrics"]:
            m = t["controllers"][c]["metrics"][name]
            x = _flown(rows, c, name)
            assert m["n"] == x.size
            np.testing.assert_allclose(m["median"]["value"], np.median(x), rtol=1e-12)
            np.testing.assert_allclose(m["p90"]["value"], np.quantile(x, 0.9), rtol=1e-12)
            assert m["max"]["value"] == x.max()
            for stat in ("median", "p90", "max"):
                e = m[stat]
                assert e["low"] <= e["value"] <= e["high"], (c, name, stat, e)
    assert bc["metrics"]["rmse_x_m"]["max"]["value"] == 76.0  # a lost run, kept; not 1e6
    assert bc["metrics"]["rmse_y_m"]["max"]["value"] < 1.0
    np.testing.assert_allclose(bc["loss_rate"]["value"], 7 / 188)
    assert "7 run(s) that lost control are kept" in s.text
    assert "9 × no hover trim" in s.text
    assert (tmp_path / "c" / "summary.md").read_text(encoding="utf-8") == s.text
    on_disk = json.loads((tmp_path / "c" / "summary.json").read_text(encoding="utf-8"))
    assert on_disk == jsonable(s.tables)


def test_intervals_match_asymptotics_and_narrow_with_more_runs(tmp_path):
    """The bootstrap interval of the median of N(0, σ²) has the asymptotic half-width
    1.96 σ √(π/2) / √n; of a loss rate p, 1.96 √(p(1−p)/n)."""
    widths = {}
    for n in (50, 800):
        rows = _rows("bc", n, 7)
        rows["rmse_z_m"] = np.random.default_rng(8).normal(1.0, 0.1, n).tolist()
        lost = np.zeros(n, dtype=bool)
        lost[: n // 10] = True  # p = 0.1 exactly
        rows["lost"] = lost.tolist()
        t = summarize(_campaign(tmp_path / f"n{n}", rows, runs=n, controllers=("bc",),
                                uncertain=None),
                      figures=False).tables
        med = t["controllers"]["bc"]["metrics"]["rmse_z_m"]["median"]
        widths[n] = med["high"] - med["low"]
        rate = t["controllers"]["bc"]["loss_rate"]
        assert rate["value"] == pytest.approx(0.1)
        assert rate["low"] < 0.1 < rate["high"]
        if n == 800:
            ref_med = 2 * 1.96 * 0.1 * math.sqrt(math.pi / 2) / math.sqrt(n)
            assert widths[n] == pytest.approx(ref_med, rel=0.3)
            ref_rate = 2 * 1.96 * math.sqrt(0.1 * 0.9 / n)
            assert rate["high"] - rate["low"] == pytest.approx(ref_rate, rel=0.2)
    # 16 times the runs: about a quarter of the width
    assert widths[800] < 0.5 * widths[50]


def test_same_seed_same_intervals_other_seed_others(tmp_path):
    d = _campaign(tmp_path / "c", _rows("bc", 60, 3), runs=60, controllers=("bc",))
    a = summarize(d, n_boot=300, seed=4, figures=False).tables
    b = summarize(d, n_boot=300, seed=4, figures=False).tables
    c = summarize(d, n_boot=300, seed=5, figures=False).tables
    assert a == b
    ma, mc = (x["controllers"]["bc"]["metrics"]["rmse_x_m"]["p90"] for x in (a, c))
    assert ma["value"] == mc["value"] and (ma["low"], ma["high"]) != (mc["low"], mc["high"])


def test_sensitivity_finds_the_quantity_the_metric_depends_on(tmp_path):
    rows = _cat(_rows("bc", 300, 11), _rows("ac", 300, 12))
    t = summarize(_campaign(tmp_path / "c", rows, runs=300), n_boot=500, figures=False).tables
    s = t["sensitivity"]
    assert s["metric"] == "rmse_y_m" and not s["skipped"]
    for c in ("bc", "ac"):
        res = s["controllers"][c]
        assert next(iter(res)) == "vehicle.mass"  # sorted by |rho|
        mass = res["vehicle.mass"]
        assert mass["value"] > 0.95 and mass["low"] <= mass["value"] <= mass["high"] <= 1.0
        # an independent quantity: |rho| ~ 1/sqrt(n) = 0.058
        assert abs(res["duct.k_duct"]["value"]) < 0.25
        assert res["duct.k_duct"]["low"] < 0 < res["duct.k_duct"]["high"]
        # reference: Pearson correlation of the ranks (continuous draws: no ties)
        sel = np.array(rows["controller"]) == c
        x = np.array(rows["draw.vehicle.mass"])[sel]
        y = np.array(rows["rmse_y_m"])[sel]
        rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
        np.testing.assert_allclose(mass["value"], np.corrcoef(rx, ry)[0, 1], rtol=1e-12)


def test_gust_ranked_by_its_order_in_the_specification(tmp_path):
    """rmse_y_m grows with the severity in the spec's order none < light < moderate; ranked
    alphabetically (light, moderate, none) the correlation would be far weaker."""
    rows = _rows("bc", 120, 5, primary=lambda m, g: 0.1 + g + np.random.default_rng(
        0).normal(0, 0.01, g.size))
    t = summarize(_campaign(tmp_path / "c", rows, runs=120, controllers=("bc",)),
                  n_boot=200, figures=False).tables
    rho = t["sensitivity"]["controllers"]["bc"]["gust"]["value"]
    code = np.array([GUST.index(v) for v in rows["draw.gust"]])
    y = np.array(rows["rmse_y_m"])
    assert rho == pytest.approx(stats.spearmanr(code, y).statistic, abs=1e-12)
    alpha = np.array([sorted(GUST).index(v) for v in rows["draw.gust"]])
    assert rho > 0.8 > abs(stats.spearmanr(alpha, y).statistic)
    assert "none = 0, light = 1, moderate = 2" in t["sensitivity"]["notes"][0]


def test_resampled_spearman_against_scipy_with_ties():
    """The bootstrap's rho of each resample, computed from run counts without sorting,
    against scipy.stats.spearmanr of the resample itself (ties in the draws and from the
    resampling)."""
    rng = np.random.default_rng(0)
    x = rng.integers(0, 4, 30).astype(float)  # a choice: many ties
    y = x + rng.normal(0, 1.5, 30)
    y[:5] = y[5]  # ties in the metric too
    idx = rng.integers(0, 30, (8, 30))
    got = summary_mod._spearman_resamples(x, y, idx)
    ref = [stats.spearmanr(x[i], y[i]).statistic for i in idx]
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    const = np.zeros((1, 30), dtype=int)  # one run drawn 30 times: no correlation
    assert np.isnan(summary_mod._spearman_resamples(x, y, const)).all()


def test_quantiles_against_numpy_and_with_infinity():
    rng = np.random.default_rng(1)
    for n in (1, 2, 7, 100):
        s = rng.normal(size=(3, n))
        q = (0.0, 0.025, 0.5, 0.9, 0.975, 1.0)
        np.testing.assert_allclose(summary_mod._quantiles(s, q),
                                   np.quantile(s, q, axis=-1).T, rtol=1e-12, atol=1e-15)
    got = summary_mod._quantiles(np.array([np.inf, 2.0, np.inf, 1.0]), (0.5, 0.9, 1.0))
    assert got[0] == pytest.approx(2.0 + 0.5 * np.inf) and np.isinf(got[1:]).all()
    assert summary_mod._quantiles(np.array([np.inf, 1.0, 3.0]), (0.5,))[0] == 3.0


def test_parts_only_is_incomplete_and_repeats_are_dropped(tmp_path):
    a, b = _rows("bc", 30, 1), _rows("ac", 25, 2, start=10)
    d = _campaign(tmp_path / "c", None, runs=100, parts=[a, b, a])  # a part read twice
    cols = load_rows(d)
    assert len(cols["controller"]) == 55
    assert sorted(zip(cols["controller"], cols["index"], strict=True)) == list(
        zip(cols["controller"], cols["index"], strict=True))  # sorted by (controller, index)
    s = summarize(d, n_boot=100, figures=False)
    t = s.tables
    assert not t["complete"] and t["origin"] == "parts"
    assert (t["rows"], t["expected"], t["files_read"]) == (55, 200, 3)
    assert t["controllers"]["bc"]["flown"] == 30 and t["controllers"]["ac"]["flown"] == 25
    assert "**Incomplete campaign**: 55 of 200 rows" in s.text
    assert any("30 repeated row(s)" in n for n in t["notes"])
    # complete once runs.parquet is written, which then is all that is read
    pq.write_table(pa.table(_cat(_rows("bc", 100, 1), _rows("ac", 100, 2))), d / "runs.parquet")
    t2 = summarize(d, n_boot=100, figures=False).tables
    assert t2["complete"] and t2["rows"] == 200 and "Incomplete" not in summarize(
        d, n_boot=10, figures=False).text


def test_figures_written(tmp_path):
    from matplotlib.image import imread

    rows = _cat(_rows("bc", 40, 1), _rows("ac", 40, 2))
    rows["lost"][3] = True
    rows["sat_rotor_s"][:40] = [0.0] * 20 + [10.0 ** (k / 4) for k in range(20)]  # symlog
    s = summarize(_campaign(tmp_path / "c", rows, runs=40), n_boot=100)
    names = sorted(p.name for p in s.figures)
    assert names == ["summary_distributions.png", "summary_sensitivity.png"]
    for p in s.figures:
        assert p.parent == tmp_path / "c"
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
        img = imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 300 and img[..., :3].std() > 0.05
        assert f"]({p.name})" in s.text


def test_tornado_skipped_without_quantities_or_rows(tmp_path):
    d = _campaign(tmp_path / "a", _rows("bc", 20, 1), runs=20, controllers=("bc",),
                  uncertain=None)
    (d / "summary_sensitivity.png").write_bytes(b"an earlier summary's")
    s = summarize(d, n_boot=50)
    assert [p.name for p in s.figures] == ["summary_distributions.png"]
    assert not (tmp_path / "a" / "summary_sensitivity.png").exists()
    assert "Skipped: no uncertain quantities in the specification." in s.text
    rows = _cat(_rows("bc", 4, 1), _rows("ac", 30, 2))
    s = summarize(_campaign(tmp_path / "b", rows, runs=30), n_boot=50, figures=False)
    sens = s.tables["sensitivity"]
    assert "bc" not in sens["controllers"] and "ac" in sens["controllers"]
    assert "fewer than 5" in sens["skipped"]["bc"] and "bc: skipped (4 flown row(s)" in s.text


def test_directory_without_campaign_or_rows(tmp_path):
    with pytest.raises(SummaryError, match=r"campaign\.json") as err:
        summarize(tmp_path)
    assert str(tmp_path) in str(err.value)
    with pytest.raises(SummaryError, match=r"no campaign\.json"):
        load_rows(tmp_path / "missing")
    d = _campaign(tmp_path / "empty", None, runs=10)
    with pytest.raises(SummaryError, match="no rows") as err:
        summarize(d)
    assert str(d) in str(err.value)
    with pytest.raises(ValueError, match="n_boot"):
        summarize(_campaign(tmp_path / "c", _rows("bc", 5, 1), runs=5), n_boot=0)


def test_matplotlib_and_scipy_imported_lazily():
    """The CLI imports this module at start: the heavy libraries load with the first figure
    or correlation, inside the functions."""
    tree = ast.parse(Path(summary_mod.__file__).read_text(encoding="utf-8"))
    top = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            top |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            top.add(node.module.split(".")[0])
    assert "numpy" in top and not top & {"matplotlib", "scipy", "pyarrow"}


def test_a_metric_zero_in_every_run_is_left_out_and_said(tmp_path):
    """The gust across the heading in calm air is 0 in every run: no table, no panel, a note."""
    rows = _cat(_rows("bc", 20, 1), _rows("ac", 20, 2))
    rows["gust_side_max_m_s"] = [0.0] * 40
    t = summarize(_campaign(tmp_path / "c", rows, runs=20), figures=False).tables
    assert "gust_side_max_m_s" not in t["metrics"] and "sat_vane_s" in t["metrics"]
    assert any("gust_side_max_m_s" in n for n in t["notes"])


def test_brief_table_quotes_the_summary(tmp_path):
    from tandemarm.campaign.summary import SummaryError, brief_table

    rows = _cat(_rows("bc", 30, 1), _rows("ac", 30, 2))
    t = summarize(_campaign(tmp_path / "c", rows, runs=30), figures=False).tables
    lines = brief_table(t, ["rmse_y_m", "rmse_x_m"])
    assert len(lines) == 4 and lines[2].startswith("| bc | 30 | 0 (0 %) |")
    med = t["controllers"]["ac"]["metrics"]["rmse_x_m"]["median"]["value"]
    assert f"{med:.4g} [" in lines[3]
    with pytest.raises(SummaryError, match="ee_max_m: not a metric"):
        brief_table(t, ["ee_max_m"])
