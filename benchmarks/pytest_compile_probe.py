"""Where the test suite's time goes: a pytest plugin that records, for every test, its wall
time and the JAX compilation events of the pytest process (tracing, lowering, XLA backend
compile: counts, seconds and the compiled functions' names), one JSON line per test.

    PYTHONPATH=benchmarks PROBE_OUT=/tmp/probe.jsonl pytest -q -p pytest_compile_probe
    python benchmarks/pytest_compile_probe.py /tmp/probe.jsonl    # the summary

Compilations in subprocesses (``tandemarm`` commands, reproduce's workers, Dask workers) are
not seen: their tests show wall time and no compile time. A loaded machine moves every
figure; compare runs made back to back. Nothing is asserted.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import time

import pytest

_acc: dict = {}


def _listener(event: str, duration: float, **kw) -> None:
    key = event.rsplit("/", 1)[-1]
    a = _acc.setdefault(key, [0, 0.0])
    a[0] += 1
    a[1] += duration
    if key == "backend_compile_duration":
        _acc.setdefault("_names", []).append((kw.get("fun_name"), round(duration, 2)))


def pytest_configure(config) -> None:
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_listener)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _acc.clear()
    t0 = time.perf_counter()
    yield
    rec = {"test": item.nodeid, "wall": round(time.perf_counter() - t0, 2), **_acc}
    with open(os.environ.get("PROBE_OUT", "probe.jsonl"), "a") as f:
        f.write(json.dumps(rec, default=str) + "\n")


def summarize(path: str, top: int = 25) -> None:
    """Print the totals, the files and the compiled functions by seconds."""
    recs = [json.loads(line) for line in open(path)]

    def secs(r, k):
        return r.get(k, [0, 0.0])[1]

    wall = sum(r["wall"] for r in recs)
    comp = sum(secs(r, "backend_compile_duration") for r in recs)
    trace = sum(secs(r, "jaxpr_trace_duration") for r in recs)
    lower = sum(secs(r, "jaxpr_to_mlir_module_duration") for r in recs)
    print(f"{len(recs)} tests, {wall:.0f} s of test wall time; in the pytest process: XLA "
          f"compile {comp:.0f} s, tracing {trace:.0f} s, lowering {lower:.0f} s")
    files: dict = collections.defaultdict(lambda: [0, 0.0, 0.0])
    names: dict = collections.defaultdict(lambda: [0, 0.0])
    for r in recs:
        f = files[r["test"].split("::")[0]]
        f[0] += 1
        f[1] += r["wall"]
        f[2] += secs(r, "backend_compile_duration")
        for n, d in r.get("_names", []):
            names[n][0] += 1
            names[n][1] += d
    print(f"\n{'wall s':>8} {'compile s':>10} {'tests':>6}  file")
    for f, (n, w, c) in sorted(files.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"{w:8.1f} {c:10.1f} {n:6d}  {f}")
    print(f"\n{'seconds':>8} {'count':>6}  compiled function")
    for n, (k, d) in sorted(names.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"{d:8.1f} {k:6d}  {n}")


if __name__ == "__main__":
    summarize(sys.argv[1] if len(sys.argv) > 1 else "probe.jsonl")
