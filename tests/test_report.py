"""The HTML report (issue 18), without a browser: what the page holds, read back from its
JSON; the replay's kinematics against the analytic pose of the arm; bad directories.

Synthetic scenario results (no simulation): the vehicle rolls φ(t) = 0.2 sin t with its arm
held at the rest posture (0, 90, 0)°, where Table 2's arm hangs straight down, so the
gripper sits at R_x(φ) (0, 0, d₁ + a₂ + a₃) in the earth frame.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tandemarm import status
from tandemarm.cli import main
from tandemarm.report import ReportError, write_report
from tandemarm.report.bundle import classic_script
from tandemarm.report.markdown import md_to_html
from tandemarm.report.page import parameter_sources
from tandemarm.report.plots import MAX_POINTS, ArrayStore
from tandemarm.report.replay import replay_runs
from tandemarm.sim import io
from tandemarm.sim.scenarios import RunSpec, Scenario, ScenarioResult

TS = 0.01  # s
N = 2000  # samples: longer than MAX_POINTS, so the page decimates


def _reach(params) -> float:
    """Gripper distance below the arm base at the rest posture (Table 2: d₁ + a₂ + a₃)."""
    a, d = np.asarray(params.arm.a), np.asarray(params.arm.d)
    return float(d[0] + a[1] + a[2])


def _traj(params, phase: float) -> dict[str, np.ndarray]:
    t = np.arange(N) * TS
    tt = np.arange(N + 1) * TS
    x = np.zeros((N + 1, 18))
    x[:, 3] = 0.2 * np.sin(tt + phase)  # roll [rad]
    x[:, 12:15] = np.asarray(params.arm.q0)
    L = _reach(params)
    phi = x[:N, 3]
    ee = np.stack([np.zeros(N), -L * np.sin(phi), L * np.cos(phi)], axis=1)
    ee_ref = np.tile([0.0, 0.0, L], (N, 1))
    wind = np.tile([0.0, 1.5, 0.0], (N, 1))
    rng = np.random.default_rng(0)
    return {"t": t, "x": x, "ok": np.ones(N, dtype=bool), "p_ref": np.zeros((N, 4)),
            "q_ref": np.tile(np.r_[np.asarray(params.arm.q0), np.zeros(6)], (N, 1)),
            "payload": np.zeros(N), "payload_est": np.zeros(N), "wind": wind,
            "ee": ee, "ee_ref": ee_ref, "omega": 450.0 + rng.normal(0, 5, (N, 4)),
            "delta": rng.normal(0, 0.02, (N, 2)), "tau": rng.normal(0, 0.2, (N, 3)),
            "tau_cmd": rng.normal(0, 0.2, (N, 3)), "sat_omega": np.zeros((N, 4)),
            "sat_delta": np.zeros((N, 2)), "sat_tau": np.zeros((N, 3))}


@pytest.fixture(scope="module")
def scenario_dir(tmp_path_factory, params) -> Path:
    """What `tandemarm scenario 3.1 --controller bc,ac` would write, synthetic: only the
    Parquet and metrics files (no figures, no scenarios.md: a partial directory)."""
    traj = {("end effector", "bc"): _traj(params, 0.0), ("end effector", "ac"): _traj(params, 1.0)}
    tr = traj[("end effector", "bc")]
    spec = RunSpec("end effector", tr["p_ref"], tr["q_ref"], tr["payload"], tr["payload_est"],
                   tr["wind"])
    sc = Scenario("3.1", "synthetic gripper task", N * TS, (spec,), {"seed": 0})
    res = ScenarioResult(sc, ("bc", "ac"), "ours", traj, {"paper_ee_error_m": 0.01})
    out = tmp_path_factory.mktemp("scen")
    io.save_results({"3.1": res}, out)
    return out


def _page(path: Path) -> tuple[str, dict]:
    text = path.read_text(encoding="utf-8")
    m = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text, re.S)
    assert m, "no report data"
    return text, json.loads(m.group(1).replace("<\\/", "</"))


def _resolve(v, arrays):
    if isinstance(v, dict) and set(v) == {"$a"}:
        return arrays[v["$a"]]
    return v


def test_report_of_a_partial_directory(scenario_dir, tmp_path):
    before = {p.name: p.read_bytes() for p in scenario_dir.iterdir()}
    lines: list[str] = []
    path = write_report(scenario_dir, out=tmp_path / "report.html", say=lines.append)
    assert path.stat().st_size < 20e6
    assert any("wrote" in s for s in lines)
    text, data = _page(path)
    # offline: every script inline, no style or image from elsewhere (the libraries' own
    # text may name web addresses: the page outside the scripts names none)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", text, flags=re.S)
    assert "<script" not in markup and "<link" not in markup
    assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", markup)
    assert "window.THREE" in text and "Plotly" in text
    kinds = [f["kind"] for f in data["figures"]]
    assert kinds == ["end_effector", "actuators"]
    arrays = data["arrays"]
    for f in data["figures"]:
        assert len(f["traces"]) > 0
        for tr in f["traces"]:
            if tr["type"] != "scatter":
                continue
            x, y = _resolve(tr["x"], arrays), _resolve(tr["y"], arrays)
            assert len(x) == len(y) <= MAX_POINTS + 1  # decimated for the page
    ee = data["figures"][0]
    legend = [t["name"].split(" ")[0] for t in ee["traces"] if t["showlegend"]]
    assert legend == ["reference", "BC", "AC", "paper:"]  # one entry per controller
    assert all(t["line"].get("dash") == "dash" for t in ee["traces"] if t["name"] == "reference")
    # the replay: the run, both controllers, every frame
    (grp,) = data["replay"]["groups"]
    (run,) = grp["runs"]
    assert run["label"] == "end effector" and list(run["controllers"]) == ["bc", "ac"]
    rec = run["controllers"]["bc"]
    assert rec["frames"] == len(arrays[rec["t"]["$a"]]) and rec["wind"] is not None
    # the data files are left as they were
    assert {p.name: p.read_bytes() for p in scenario_dir.iterdir()} == before
    # what a full reproduction has and this folder lacks is named
    assert "audit/audit.json" in text and "controller_*.json" in text


def test_replay_puts_the_gripper_where_table_2_puts_it(params):
    """Rolling by φ with the arm hanging: gripper at (0, −L sin φ, L cos φ), the body's
    quaternion (sin φ/2, 0, 0, cos φ/2), the arm base at the CG."""
    tr = _traj(params, 0.3)
    store = ArrayStore(digits=12)
    rec = replay_runs(params, [(("k",), tr)], store, hz=20.0)[("k",)]
    arrays = {i: a for i, a in enumerate(store._arrays)}
    t = arrays[rec["t"]["$a"]]
    links = arrays[rec["links"]["$a"]].reshape(-1, 4, 3)
    quat = arrays[rec["quat"]["$a"]].reshape(-1, 4)
    assert rec["frames"] == t.size == 1 + math.ceil((N - 1) / 5)  # 20 Hz of 100 Hz, last kept
    phi = 0.2 * np.sin(t + 0.3)
    L = _reach(params)
    np.testing.assert_allclose(links[:, 3], np.stack([0 * phi, -L * np.sin(phi),
                                                      L * np.cos(phi)], 1), atol=1e-12)
    np.testing.assert_allclose(links[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(quat), np.abs(np.stack(
        [np.sin(phi / 2), 0 * phi, 0 * phi, np.cos(phi / 2)], 1)), atol=1e-12)
    assert rec["wind_max_m_s"] == pytest.approx(1.5)


def test_replay_stops_where_the_run_left_the_envelope(params):
    tr = _traj(params, 0.0)
    tr["x"][1200:, 0] = 1e3  # 1 km away: outside LOST_CONTROL from sample 1200
    rec = replay_runs(params, [(("k",), tr)], ArrayStore())[("k",)]
    assert rec["diverged_at"] == pytest.approx(1200 * TS)
    assert rec["frames"] == 1 + math.ceil(1199 / 5)


def test_bad_directories_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ReportError, match="no such directory"):
        write_report(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match=r"scenario_\*\.parquet"):
        write_report(tmp_path / "empty")
    assert main(["report", str(tmp_path / "empty")]) == status.BAD_INPUT
    err = capsys.readouterr().err
    assert "tandemarm report: error:" in err and "campaign.json" in err
    assert not (tmp_path / "empty" / "report.html").exists()


def test_an_unreadable_scenario_file_is_left_out_and_said(scenario_dir, tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    for p in scenario_dir.iterdir():
        (d / p.name).write_bytes(p.read_bytes())
    (d / "scenario_9.parquet").write_bytes(b"an earlier run's")
    text, data = _page(write_report(d))
    assert "scenario_9.parquet: not readable" in text
    assert len(data["figures"]) == 2


def test_report_cli_writes_and_prints_the_path(scenario_dir, tmp_path, capsys):
    d = tmp_path / "c"
    d.mkdir()
    for p in scenario_dir.iterdir():
        (d / p.name).write_bytes(p.read_bytes())
    assert main(["report", str(d)]) == status.OK
    assert f"report: {d / 'report.html'}" in capsys.readouterr().out
    assert (d / "report.html").stat().st_size > 0


def _campaign(d: Path, params) -> Path:
    """A two-controller campaign of mission 3.1: rows, its summary and one kept run each."""
    from tandemarm.campaign.schema import METRICS, SEED_COLUMNS
    from tandemarm.campaign.summary import mission_metrics

    d.mkdir()
    rng = np.random.default_rng(1)
    n = 12
    rows: dict[str, list] = {"controller": ["bc"] * n + ["wbc"] * n,
                             "index": list(range(n)) * 2,
                             "draw.vehicle.mass": rng.uniform(-0.1, 0.1, 2 * n).tolist()}
    for s in SEED_COLUMNS:
        rows[s] = rng.integers(0, 2**31, 2 * n).tolist()
    defined = {m.name for m in mission_metrics("3.1")}
    for m in METRICS:
        rows[m.name] = (rng.lognormal(-3, 1, 2 * n) if m.name in defined
                        else np.full(2 * n, np.nan)).tolist()
    rows |= {"lost": [False] * (2 * n - 1) + [True], "lost_at_s": [math.nan] * 2 * n,
             "diverged": [False] * 2 * n, "diverged_at_s": [math.nan] * 2 * n,
             "error": [""] * 2 * n, "traj_file": [""] * 2 * n}
    pq.write_table(pa.table(rows), d / "runs.parquet")
    source = {"campaign": {"name": "synthetic", "mission": "3.1", "controllers": ["bc", "wbc"],
                           "runs": n, "seed": 0},
              "uncertain": {"vehicle.mass": {"dist": "uniform", "relative": True,
                                             "low": -0.1, "high": 0.1}}}
    (d / "campaign.json").write_text(json.dumps({"digest": "cd" * 32, "source": source}))
    (d / "traj").mkdir()
    for c in ("bc", "wbc"):
        tr = _traj(params, 0.0)
        np.savez(d / "traj" / f"{c}-0000000.npz", t=tr["t"], labels=np.array(["end effector"]),
                 **{f"0.{k}": tr[k] for k in ("x", "ee", "ee_ref", "wind")})
    return d


def test_campaign_summarize_report(tmp_path, params, capsys):
    d = _campaign(tmp_path / "camp", params)
    assert main(["campaign", "summarize", str(d), "--no-figures", "--report"]) == status.OK
    assert "report:" in capsys.readouterr().out
    text, data = _page(d / "report.html")
    kinds = [f["kind"] for f in data["figures"]]
    assert kinds == ["campaign_distributions", "campaign_sensitivity"]
    boxes = [t for t in data["figures"][0]["traces"] if t["type"] == "box"]
    assert len(boxes) == 2 * len(data["figures"][0]["layout"]["annotations"])  # 2 per metric
    (grp,) = data["replay"]["groups"]
    assert [r["label"] for r in grp["runs"]] == ["run 0"]
    assert list(grp["runs"][0]["controllers"]) == ["bc", "wbc"]
    assert "Campaign summary" in text


def test_parameter_sources_read_the_comment_beside_each_value():
    from importlib import resources

    src = parameter_sources((resources.files("tandemarm") / "data" / "paper.toml").read_text())
    assert "Table 1" in src["vehicle.mass"]
    assert "root pitch" in src["rotor.theta0"]  # theta0_deg in the file
    assert "products of inertia" in src["vehicle.inertia"]  # a continuation line


def test_markdown_tables_lists_and_escapes():
    h = md_to_html("# T\n\nsome **bold** `x<y`\n\n| a | b \\| c |\n|---|---|\n| 1 | 2 |\n\n"
                   "- i\n- j\n")
    assert "<h2>T</h2>" in h and "<strong>bold</strong>" in h and "<code>x&lt;y</code>" in h
    assert "<th>b | c</th>" in h and "<td>2</td>" in h and "<li>j</li>" in h


def test_classic_script_converts_imports_and_exports():
    src = ("import { A, B as C } from './dep.js';\nconst D = A + C;\nexport { D, A as E };\n"
           "export { F } from './dep.js';\n")
    out = classic_script(src, "m", {"./dep.js": "dep"})
    assert 'const {A: A, B: C} = __tmods["dep"];' in out
    assert 'return {D: D, E: A, F: __tmods["dep"].F};' in out
    with pytest.raises(ValueError, match="not bundled"):
        classic_script(src, "m", {})
    with pytest.raises(ValueError, match="does not read"):
        classic_script("export default 1;\n", "m", {})


def test_cli_import_loads_no_plotly():
    code = ("import sys, tandemarm.cli; "
            "print('plotly' in sys.modules, 'tandemarm.report' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_reproduce_final_step_reports_its_error_and_its_file(scenario_dir, tmp_path):
    from tandemarm.reproduce import _final_report

    path, err = _final_report(tmp_path)  # nothing to report: the error, no file
    assert path is None and err.startswith("ReportError:") and "campaign.json" in err
    d = tmp_path / "out"
    (d / "scenarios").mkdir(parents=True)
    for p in scenario_dir.iterdir():
        (d / "scenarios" / p.name).write_bytes(p.read_bytes())
    path, err = _final_report(d)
    assert err is None and path == d / "report.html" and path.stat().st_size > 0
