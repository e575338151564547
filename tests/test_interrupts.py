"""Interrupted main jobs (issue 14): Ctrl-C ends ``tandemarm reproduce`` with exit status 130,
cancels the queued stages and leaves no worker behind; a SIGKILLed parent's workers exit
within seconds (their parent-death watch) instead of running on and writing files.

Each test starts the real command in a subprocess and sends the signal once its workers have
started their stages (the stage logs exist), then watches the worker processes and the output
folder.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tandemarm import status

pytestmark = pytest.mark.slow


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = (Path("/proc") / str(pid) / "stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in root.rglob("*") if p.is_file()}


def _start(out: Path) -> tuple[subprocess.Popen, list[int]]:
    """``tandemarm reproduce --jobs 2`` started, once both workers run a stage."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "tandemarm.cli", "reproduce", "--jobs",
                             "2", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    t_end = time.monotonic() + 120.0
    while time.monotonic() < t_end:
        logs = list((out / "logs").glob("*.log")) if (out / "logs").exists() else []
        if len(logs) >= 2 and all(p.stat().st_size > 0 for p in logs):
            break
        assert proc.poll() is None, proc.communicate()[0]
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("the workers did not start a stage within 120 s")
    time.sleep(1.0)
    workers = [c for c in _children(proc.pid) if _alive(c)]
    assert len(workers) >= 2, workers
    return proc, workers


def test_ctrl_c_cancels_the_queue_and_leaves_no_worker(tmp_path):
    out = tmp_path / "out"
    proc, workers = _start(out)
    proc.send_signal(signal.SIGINT)
    console, _ = proc.communicate(timeout=60)
    assert proc.returncode == status.INTERRUPTED, console
    assert "interrupted" in console and "Traceback" not in console, console
    t_end = time.monotonic() + 5.0
    while any(_alive(w) for w in workers) and time.monotonic() < t_end:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "a worker outlived the interrupted job"
    before = _snapshot(out)
    time.sleep(3.0)
    assert _snapshot(out) == before, "files were written after the job ended"
    times = json.loads((out / "logs" / "times.json").read_text())
    assert times["interrupted"] is True
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["exit_status"] == status.INTERRUPTED
    assert "done" not in manifest["stages"].values()  # interrupted before any stage ended
    assert not (out / "scenarios").exists()  # the queued and running stages wrote nothing


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    out = tmp_path / "out"
    proc, workers = _start(out)
    proc.kill()  # as the out-of-memory killer does: the parent only, no cleanup
    proc.communicate(timeout=30)
    t0 = time.monotonic()
    while any(_alive(w) for w in workers) and time.monotonic() - t0 < 10.0:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "workers ran on after their parent died"
    assert time.monotonic() - t0 < 5.0
