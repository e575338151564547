"""The main job (`tandemarm reproduce`): compiling ahead of the design, the parallel stages."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.monitoring
import numpy as np
import pytest

from tandemarm import load_params
from tandemarm.control.composite import design_composite, placeholder_design
from tandemarm.sim.composite_loop import composite_block_params


@pytest.fixture(scope="module")
def params():
    return load_params()


def _structure(design, adaptive):
    bp = composite_block_params(design, adaptive=adaptive)
    leaves, tree = jax.tree.flatten(bp)
    return tree, [(np.shape(x), np.asarray(x).dtype) for x in leaves]


@pytest.mark.parametrize("gains", ["paper", "ours"])
def test_placeholder_design_has_the_structure_of_a_real_one(params, gains):
    """Same pytree (static L1 fields included) and leaf shapes/dtypes as a real design,
    so a loop compiled on it serves the real one; different values."""
    real = design_composite(params, gains)
    ph = placeholder_design(params)
    for adaptive in (False, True):
        assert _structure(ph, adaptive) == _structure(real, adaptive)
    assert not np.allclose(ph.x_trim, real.x_trim)


@pytest.mark.slow
def test_compile_scenarios_then_run_compiles_nothing_more(params):
    """After compile_scenarios, run_scenarios with the real design compiles no program that
    takes more than 0.5 s (the loop takes > 10 s, the per-sample kernel > 2 s). That the
    result is the usual one is checked end to end below (scenario 2 against this process)."""
    from tandemarm.sim.scenarios import compile_scenarios, run_scenarios

    design = design_composite(params, "ours")
    kw = dict(controllers=("bc",), seed=0)
    compile_scenarios(["3.1"], params, **kw)
    seen: list[float] = []

    def listen(event: str, secs: float, **_) -> None:
        if event == "/jax/core/compile/backend_compile_duration":
            seen.append(secs)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        res = run_scenarios(["3.1"], params, design=design, **kw)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert max(seen, default=0.0) < 0.5, seen
    tr = res["3.1"].traj[("end effector", "bc")]
    assert np.all(tr["ok"]) and np.all(np.isfinite(tr["ee"]))


@pytest.mark.slow
def test_reproduce_with_two_processes_writes_everything(tmp_path):
    """The whole job on two worker processes from empty caches: every file, the stage logs
    and times, and the scenario metrics equal to those of the design it wrote, flown again
    in this process (scenario 2, BC and AC)."""
    from tandemarm import status
    from tandemarm.sim.metrics import lost_runs

    out = tmp_path / "out"
    (out / "scenarios").mkdir(parents=True)
    (out / "scenarios" / "scenario_9.parquet").write_bytes(b"an earlier run's")
    env = dict(os.environ, TANDEMARM_CACHE=str(tmp_path / "cache" / "jax"))
    exe = Path(sys.executable).with_name("tandemarm")
    proc = subprocess.run([str(exe), "reproduce", "--out", str(out), "--jobs", "2"], env=env,
                          capture_output=True, text=True, timeout=1500)
    # the paper's controllers lose control in some of seed 0's runs: done, exit status 3
    assert proc.returncode == status.LOST, proc.stdout[-3000:] + proc.stderr[-3000:]
    for f in ("trim.json", "audit/audit.md", "controller_published.json",
              "controller_ours.json", "controller_ours.composite.json", "controller_wbc.json",
              "scenarios/scenarios.md", "scenarios/metrics_2.json", "scenarios/metrics_4.json",
              "scenarios/figures/fig17_scenario_2_tracking.png"):
        assert (out / f).stat().st_size > 0, f
    times = json.loads((out / "logs" / "times.json").read_text())
    assert times["jobs"] == 2 and not times["failed"]
    assert set(times["stages_s"]) == {"trim", "audit", "design-published", "design-ours",
                                      "design-wbc", "scenarios"}
    assert "[scenarios" in proc.stdout and "compiled in" in proc.stdout
    assert "simulated in" in (out / "logs" / "scenarios.log").read_text()
    # the manifest: every file of this run with its hash, the earlier run's file as stale,
    # the lost runs those of the metrics files
    import hashlib

    man = json.loads((out / "manifest.json").read_text())
    assert man["exit_status"] == status.LOST and set(man["stages"].values()) == {"done"}
    assert man["stale"] == ["scenarios/scenario_9.parquet"]
    assert "scenario_9.parquet" in proc.stdout
    for rel, f in man["files"].items():
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == f["sha256"], rel
    assert "scenarios/scenarios.md" in man["files"] and "logs/times.json" in man["files"]
    # the final step: the report of this run (it reads the scenario_9 file and leaves it
    # out), listed by the manifest written again after it
    assert f"report: {out / 'report.html'}" in proc.stdout
    assert man["report"] == "done" and "report.html" in man["files"]
    assert 0 < times["report_s"] < 60
    metrics = {p.stem.removeprefix("metrics_"): json.loads(p.read_text())
               for p in (out / "scenarios").glob("metrics_*.json")}
    lost = lost_runs(metrics)
    assert lost and sorted([r["scenario"], r["run"], r["controller"], r["time_s"]]
                           for r in man["lost_control"]) == sorted(list(r) for r in lost)

    from tandemarm.control.composite import CompositeDesign
    from tandemarm.sim.scenarios import run_scenarios

    design = CompositeDesign.from_json((out / "controller_ours.composite.json").read_text())
    mine = run_scenarios(["2"], load_params(), design=design, seed=0, noise=True)["2"].metrics
    theirs = json.loads((out / "scenarios" / "metrics_2.json").read_text())
    assert set(theirs["runs"]["random joints"]) == {"bc", "ac", "ac-rt", "wbc"}
    for c in ("bc", "ac"):
        for axis in ("x", "y", "z", "psi_deg"):
            assert mine["table3"]["ours"][c][axis] == pytest.approx(
                theirs["table3"]["ours"][c][axis], rel=1e-6), (c, axis)
