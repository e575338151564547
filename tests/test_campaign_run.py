"""Campaign runs (issue 17): in one process, on a local Dask cluster, on a scheduler the test
starts, killed and resumed; a changed specification refused; a diverging run is a row.

The campaign: scenario 3.1 with the BC, 6 runs in batches of 2, mass ±10 % and the vehicle's
inertia either nominal or 1000× smaller (−99.9 %). With seed 0 run 1 draws the tiny inertia:
the attitude loop, designed on the nominal vehicle, then has 1000× its loop gain and the
state overflows within a fraction of a second — a diverged row, beside a healthy run in the
same batch.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tandemarm import status
from tandemarm.campaign.runner import CampaignDirError, run_campaign
from tandemarm.campaign.schema import KEEP_SAMPLE, PRIMARY
from tandemarm.campaign.spec import load_campaign

SPEC = """
[campaign]
name = "test"
mission = "3.1"
controllers = ["bc"]
runs = 6
seed = 0

[uncertain."vehicle.mass"]
dist = "uniform"
relative = true
low = -0.1
high = 0.1

[uncertain."vehicle.inertia"]
dist = "choice"
relative = true
values = [0.0, 0.0, -0.999]
"""
BATCH = 2

pytestmark = [pytest.mark.heavy, pytest.mark.slow]


def _rows(d: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(d / "runs.parquet").to_pylist()


def _same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for r, s in zip(a, b, strict=True):
        assert r.keys() == s.keys()
        for k in r:
            x, y = r[k], s[k]
            both_nan = isinstance(x, float) and isinstance(y, float) and math.isnan(x) \
                and math.isnan(y)
            assert x == y or both_nan, f"run {r['index']} column {k}: {x!r} != {y!r}"


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "camp.toml"
    p.write_text(SPEC, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory) -> tuple[Path, list[dict]]:
    """The campaign flown uninterrupted in this process."""
    d = tmp_path_factory.mktemp("ref") / "camp"
    res = run_campaign(load_campaign(spec), d, workers=0, batch_size=BATCH)
    assert res.complete and res.flown == 6
    return d, _rows(d)


def test_rows_are_the_campaign(spec, reference):
    """Every run once, its draws as the specification draws them, the tiny-inertia runs
    diverged (and only they), the kept trajectories on disk."""
    camp = load_campaign(spec)
    d, rows = reference
    assert [r["index"] for r in rows] == list(range(6))
    tiny = []
    for r in rows:
        draw = camp.draw(r["index"])
        assert r["draw.vehicle.mass"] == draw.values["vehicle.mass"]
        assert r["draw.vehicle.inertia"] == draw.values["vehicle.inertia"]
        assert r["noise_seed"] == draw.noise_seed and r["error"] == ""
        if draw.values["vehicle.inertia"] < -0.5:
            tiny.append(r["index"])
            assert r["diverged"] and r["lost"] and 0.0 <= r["diverged_at_s"] < 1.0
        else:
            assert not r["diverged"] and math.isnan(r["diverged_at_s"])
            assert 0.05 < r["ee_max_m"] < 2.0  # the BC's gripper error (docs/simulation.md)
    assert tiny and len(tiny) < 6  # the seed gives both kinds (run 1 diverges)
    kept = [r["index"] for r in rows if r["traj_file"]]
    assert set(range(KEEP_SAMPLE)) <= set(kept)
    worst = max(rows, key=lambda r: r[PRIMARY["3.1"]])
    assert worst["traj_file"] and (d / worst["traj_file"]).is_file()
    import numpy as np

    with np.load(d / rows[0]["traj_file"]) as z:
        assert z["0.x"].shape == (z["t"].shape[0] + 1, 18)


def test_local_cluster_gives_identical_rows(spec, reference, tmp_path):
    res = run_campaign(load_campaign(spec), tmp_path / "c", workers=2, batch_size=BATCH)
    assert res.complete
    _same(_rows(tmp_path / "c"), reference[1])


def test_local_cluster_workers_allocate_as_this_process(monkeypatch):
    """The campaign's local cluster starts its workers without distributed's
    MALLOC_TRIM_THRESHOLD_ (it cost a run 67-69 ms of a core against 54-58 ms,
    runner._TRIM_KEY), keeping distributed's one BLAS thread per worker; a value the user
    exported still reaches them."""
    import os

    from dask.distributed import Client

    from tandemarm.campaign.runner import local_cluster

    def env() -> tuple:
        return (os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("OPENBLAS_NUM_THREADS"))

    for exported, expect in ((None, None), ("1000000", "1000000")):
        if exported is None:
            monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
        else:
            monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", exported)
        with local_cluster(1) as cluster, Client(cluster) as client:
            assert list(client.run(env).values()) == [(expect, "1")]


def test_a_vmapped_batch_gives_the_same_rows_to_rounding(spec, reference, tmp_path,
                                                        monkeypatch):
    """Where a single run is not one function (tandemarm's XLA option off) a batch is one
    vmapped program, padded to the batch size; its rows are the lanes' to rounding, the
    diverged runs still rows."""
    import jax

    from tandemarm.sim.closed_loop import Loop

    monkeypatch.setattr(Loop, "one_function", lambda self: False)
    monkeypatch.setenv("TANDEMARM_PROGRAM_CACHE", "0")  # the patched method is not in the key
    jax.clear_caches()
    try:
        res = run_campaign(load_campaign(spec), tmp_path / "v", workers=0,
                           batch_size=BATCH + 1)
    finally:  # the loops traced with the other solver must not serve the later tests
        jax.clear_caches()
    assert res.complete and res.flown == 6
    rows = _rows(tmp_path / "v")
    assert [r["index"] for r in rows] == list(range(6))
    for r, s in zip(rows, reference[1], strict=True):
        assert r["diverged"] == s["diverged"] and r["lost"] == s["lost"]
        if not s["diverged"]:
            for k in ("ee_max_m", "ee_rms_m", "rmse_x_m", "rmse_y_m", "rmse_z_m"):
                assert r[k] == pytest.approx(s[k], rel=1e-9), (r["index"], k)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args[:4]} exited early with {proc.returncode}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{path} not written within {timeout} s")
        time.sleep(0.1)


def test_a_running_scheduler_gives_identical_rows(spec, reference, tmp_path):
    """A real Dask scheduler and worker, started here as their own processes."""
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                               "--scheduler-file", str(sched_file), "--port", "0",
                               "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    try:
        _wait_for(sched_file, procs[0], 60)
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                       "--scheduler-file", str(sched_file), "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        addr = json.loads(sched_file.read_text())["address"]
        from dask.distributed import Client

        with Client(addr, timeout="60s") as cl:
            cl.wait_for_workers(1, timeout=60)
        res = run_campaign(load_campaign(spec), tmp_path / "c", scheduler=addr,
                           batch_size=BATCH)
        assert res.complete
        _same(_rows(tmp_path / "c"), reference[1])
    finally:
        for p in reversed(procs):
            p.kill()
            p.wait(30)


#: ``python -m tandemarm.cli`` with Python's Ctrl-C handler installed first. A shell without
#: job control starts a background command (``make test &``) with SIGINT ignored; the
#: children inherit that, Python then installs no handler, and the interrupted campaign ran
#: to its end (exit 0) in such a run. (No ``preexec_fn``: a fork of the JAX-threaded test
#: process.)
_CLI_WITH_CTRL_C = [sys.executable, "-c",
                    "import runpy, signal, sys; "
                    "signal.signal(signal.SIGINT, signal.default_int_handler); "
                    "sys.argv[0] = 'tandemarm'; "
                    "runpy.run_module('tandemarm.cli', run_name='__main__')"]


def _until_a_part(cmd: list[str], d: Path) -> subprocess.Popen:
    """``cmd`` started, returned once its first batch's part is on disk."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    while not any((d / "parts").glob("*.parquet")):
        if proc.poll() is not None or time.monotonic() - t0 > 400:
            proc.kill()
            raise AssertionError(f"no batch finished (exit {proc.poll()}): "
                                 f"{proc.communicate()[0]}")
        time.sleep(0.01)
    return proc


def test_sigkill_midway_then_resume(spec, reference, tmp_path):
    """Killed (SIGKILL) after its first batch is written and before the last, the campaign
    started again flies only what is missing: every run once, the same rows."""
    d = tmp_path / "c"
    cmd = [sys.executable, "-m", "tandemarm.cli", "campaign", "run", str(spec), "--out",
           str(d), "--workers", "0", "--batch", str(BATCH)]
    proc = _until_a_part(cmd, d)
    try:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        proc.kill()
    parts = sorted(p.name for p in (d / "parts").glob("*.parquet"))
    assert 1 <= len(parts) < 3 and not (d / "runs.parquet").exists()  # killed mid-way
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == status.OK, out.stderr
    assert f"{2 * len(parts)} of 6 done" in out.stdout  # only the missing runs flown
    _same(_rows(d), reference[1])


def test_another_spec_is_refused(spec, reference, tmp_path):
    d = reference[0]
    changed = tmp_path / "changed.toml"
    changed.write_text(SPEC.replace("runs = 6", "runs = 7"), encoding="utf-8")
    with pytest.raises(CampaignDirError, match="holds another campaign"):
        run_campaign(load_campaign(changed), d, workers=0)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("not a campaign")
    with pytest.raises(CampaignDirError, match="not a campaign directory"):
        run_campaign(load_campaign(spec), tmp_path / "other", workers=0)


def test_index_seeds_fly_what_tandemarm_scenario_flies(tmp_path):
    """With ``seeds = "index"`` and no uncertainty, run i is ``run_scenarios(seed=i)``: the
    same noise and references through another program (a batch of vehicles), equal to
    rounding."""
    from tandemarm.campaign.spec import parse_campaign
    from tandemarm.sim.scenarios import run_scenarios

    raw = {"campaign": {"mission": "3.1", "controllers": ["bc"], "runs": 2,
                        "seeds": "index", "noise": True}}
    res = run_campaign(parse_campaign(raw), tmp_path / "c", workers=0, batch_size=BATCH)
    assert res.complete
    rows = _rows(tmp_path / "c")
    for i, r in enumerate(rows):
        m = run_scenarios(["3.1"], controllers=("bc",), seed=i, noise=True)["3.1"].metrics
        ref = m["runs"]["end effector"]["bc"]
        assert r["ee_max_m"] == pytest.approx(ref["ee_error"]["max_norm_m"], rel=1e-9)
        assert r["ee_rms_m"] == pytest.approx(ref["ee_error"]["rms_norm_m"], rel=1e-9)
        assert r["rmse_y_m"] == pytest.approx(ref["rmse"]["y"], rel=1e-9)
    assert rows[0]["ee_max_m"] != rows[1]["ee_max_m"]  # the seeds differ


def test_ctrl_c_on_a_cluster_then_resume(reference, tmp_path):
    """Ctrl-C (SIGINT) while a local cluster flies: exit status 130, the finished batches
    kept, no worker process left; started again it completes, and its runs are the
    uninterrupted campaign's (10 runs here, 5 batches, so the interrupt lands mid-way; a run's
    draw does not depend on the number of runs, so runs 0-5 are the reference's)."""
    psutil = pytest.importorskip("psutil")  # a dependency of distributed
    spec10 = tmp_path / "camp10.toml"
    spec10.write_text(SPEC.replace("runs = 6", "runs = 10"), encoding="utf-8")
    d = tmp_path / "c"
    cmd = [*_CLI_WITH_CTRL_C, "campaign", "run", str(spec10), "--out", str(d), "--workers",
           "2", "--batch", str(BATCH)]
    proc = _until_a_part(cmd, d)
    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
        assert kids  # the cluster's processes
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == status.INTERRUPTED, out
    assert "interrupted" in out and not (d / "runs.parquet").exists()
    _, alive = psutil.wait_procs(kids, timeout=30)
    assert not alive, f"processes left after Ctrl-C: {[p.cmdline()[:3] for p in alive]}"
    done = len(list((d / "parts").glob("*.parquet")))
    assert 1 <= done < 5
    res = subprocess.run([*cmd[:-4], "--workers", "0", "--batch", str(BATCH)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == status.OK, res.stderr
    assert f"{2 * done} of 10 done" in res.stdout
    rows = _rows(d)
    assert [r["index"] for r in rows] == list(range(10))
    drop = lambda rs: [{k: v for k, v in r.items() if k != "traj_file"} for r in rs]  # noqa: E731
    _same(drop(rows[:6]), drop(reference[1]))  # the worst runs kept differ over 10 runs
