"""The ``tandemarm`` command line: subcommands mirror the pipeline.

This module parses arguments, calls the library and prints; the work is in
:mod:`tandemarm.stages` (each stage to its files) and :mod:`tandemarm.reproduce` (the main
job, every stage scheduled). Subcommands: ``trim``, ``linearize`` (hover Jacobians, eqs
16–17), ``audit``, ``design``, ``design-wbc``, ``reproduce``, ``identify``, ``scenario``,
``targets``, ``campaign`` (``run``, ``summarize``: :mod:`tandemarm.campaign`) and
``report`` (the HTML report of an output folder: :mod:`tandemarm.report`); exit statuses are
:mod:`tandemarm.status`'s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from tandemarm import stages, status, xla
from tandemarm.control.arm import UnreachableError
from tandemarm.control.wbc import design_wbc, gains_with
from tandemarm.files import dumps
from tandemarm.linearize import INPUT_NAMES, STATE_NAMES, linearize_hover
from tandemarm.params import ParameterError, load_params
from tandemarm.reproduce import reproduce
from tandemarm.sim.controllers import names as controller_names
from tandemarm.sim.integrate import SimulationDiverged
from tandemarm.sim.metrics import describe_lost, lost_runs
from tandemarm.sim.scenarios import SCENARIOS, run_scenarios
from tandemarm.trim import TrimError, hover_trim, require_flyable
from tandemarm.xla import enable_compilation_cache

__all__ = ["main"]


def _posture(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise SystemExit(f"--posture: expected three angles in degrees, e.g. 0,90,0; got {text!r}"
                         ) from exc
    if len(vals) != 3:
        raise SystemExit(f"--posture: expected three angles in degrees, got {len(vals)}")
    return np.radians(vals)


def _cmd_trim(args: argparse.Namespace) -> int:

    params = load_params(args.config)
    tr = hover_trim(params, _posture(args.posture), args.payload)
    rec = stages.trim_record(tr, params)
    print(dumps(rec) if args.json else stages.format_trim(rec))
    return 0


def _fmt_matrix(M: np.ndarray, rows: tuple[str, ...], cols: tuple[str, ...]) -> str:
    head = " " * 8 + "".join(f"{c:>10}" for c in cols)
    lines = [head] + [f"{r:>8}" + "".join(f"{v:10.4f}" for v in row)
                      for r, row in zip(rows, M, strict=True)]
    return "\n".join(lines)


def _cmd_linearize(args: argparse.Namespace) -> int:

    params = load_params(args.config)
    m = linearize_hover(params, _posture(args.posture), args.payload)
    ev = m.eigenvalues
    ev = ev[np.lexsort((ev.imag, ev.real))]
    if args.json:
        print(json.dumps({"states": STATE_NAMES, "inputs": INPUT_NAMES, "A": m.A.tolist(),
                          "B": m.B.tolist(), "eigenvalues_real": ev.real.tolist(),
                          "eigenvalues_imag": ev.imag.tolist(),
                          "trim": stages.trim_record(m.trim, params)}, indent=2))
        return 0
    print(f"hover linearisation (eqs 16-17), posture {np.degrees(m.trim.x[12:15]).round(3)} deg, "
          f"payload {m.trim.payload:g} kg; x_b = [u v w p q r phi theta psi], SI units")
    print("A =")
    print(_fmt_matrix(m.A, STATE_NAMES, STATE_NAMES))
    print("B =")
    print(_fmt_matrix(m.B, STATE_NAMES, INPUT_NAMES))
    print("eigenvalues of A [1/s]:")
    for e in ev:
        print(f"  {e.real:+.5f} {e.imag:+.5f}j")
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    stages.audit(load_params(args.config), Path(args.out), calibrate=not args.no_calibrate)
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    params = None if args.model == "published" else load_params(args.config)
    stages.design(args.model, params, Path(args.out), starts=args.starts, seed=args.seed)
    return 0


def _cmd_design_wbc(args: argparse.Namespace) -> int:
    # --out is not a folder: checked by the parser, before minutes of work
    stages.design_wbc(load_params(args.config), Path(args.out), both_models=args.both_models)
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    # a flight that diverges or leaves the hover envelope raises FlightDeparted, a
    # SimulationDiverged: main() reports it with exit status LOST
    stages.identify(load_params(args.config), Path(args.out), seed=args.seed)
    return 0


def _controllers(text: str, cmd: str) -> tuple[str, ...]:
    """``--controller``: registered names separated by commas, ``both`` (BC, AC) or ``all``."""
    known = controller_names()
    if text == "all":
        return known
    if text == "both":
        return ("bc", "ac")
    out = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    bad = [c for c in out if c not in known]
    if bad or not out:
        raise SystemExit(f"tandemarm {cmd}: --controller {text!r}: unknown {bad or 'none'}; "
                         f"allowed: {', '.join(known)} (comma-separated), both (bc,ac) or "
                         "all")
    return out


def _wbc_designs(args: argparse.Namespace, params, controllers, cmd: str) -> dict | None:
    """``--wbc-gain KEY=VALUE`` overrides: the whole-body controller designed with them."""
    items = getattr(args, "wbc_gain", None) or []
    if not items:
        return None
    try:
        gains = gains_with(items)
    except ValueError as e:
        raise SystemExit(f"tandemarm {cmd}: --wbc-gain: {e}") from None
    if "wbc" not in controllers:
        raise SystemExit(f"tandemarm {cmd}: --wbc-gain needs the wbc controller "
                         f"(--controller {','.join(controllers)} has none)")
    return {"wbc": design_wbc(params, gains=gains)}


def _cmd_scenario(args: argparse.Namespace) -> int:
    names = list(SCENARIOS) if "all" in args.names else args.names
    bad = [n for n in names if n not in SCENARIOS]
    if bad:
        raise SystemExit(f"tandemarm scenario: unknown scenario(s) {bad}; allowed "
                         f"{', '.join(SCENARIOS)} or all")
    controllers = _controllers(args.controller, "scenario")
    params = load_params(args.config)
    require_flyable(params)  # an impossible trim stops here, not after minutes
    designs = _wbc_designs(args, params, controllers, "scenario")
    out = Path(args.out)
    t0 = time.perf_counter()
    results = run_scenarios(names, params, controllers=controllers, gains=args.gains,
                            designs=designs,
                            seed=args.seed, noise=args.noise, delay=args.delay, gust=args.gust,
                            sat_aware=not args.plain_l1,
                            progress=lambda s: print(f"  {s}", flush=True))
    print(f"simulated in {time.perf_counter() - t0:.1f} s; writing results", flush=True)
    stages.scenarios(results, out)
    if args.report:
        _write_report(out)
    return _lost_status("scenario", {n: r.metrics for n, r in results.items()})


def _write_report(directory: Path) -> Path:
    """``DIR/report.html`` (:func:`tandemarm.report.write_report`), its path printed."""
    from tandemarm.report import write_report  # lazy: plotly, three.js

    path = write_report(directory, say=lambda s: print(f"  {s}", flush=True))
    print(f"report: {path}", flush=True)
    return path


def _cmd_report(args: argparse.Namespace) -> int:
    from tandemarm.report import ReportError

    try:
        _write_report(Path(args.dir))
    except ReportError as err:
        print(f"tandemarm report: error: {err}", file=sys.stderr)
        return status.BAD_INPUT
    return status.OK


def _lost_status(cmd: str, metrics: dict) -> int:
    """:data:`tandemarm.status.LOST` with the lost runs named on stderr, or OK."""
    lost = lost_runs(metrics)
    if not lost:
        return status.OK
    runs = describe_lost(lost)
    print(f"tandemarm {cmd}: {len(lost)} run{'s' if len(lost) > 1 else ''} lost control "
          f"(results written; exit status {status.LOST}): {runs}", file=sys.stderr)
    return status.LOST


def _seeds(text: str) -> list[int]:
    """``--seeds``: ``A:B`` (A..B−1), ``A-B`` (A..B) or a comma list."""
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":"))
            out = list(range(a, b))
        elif "-" in text.strip("-"):
            a, b = (int(v) for v in text.split("-"))
            out = list(range(a, b + 1))
        else:
            out = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"tandemarm targets: --seeds {text!r}: expected A:B, A-B or a comma "
                         "list of non-negative integers") from None
    if not out or min(out) < 0:
        raise SystemExit(f"tandemarm targets: --seeds {text!r}: need at least one seed, all "
                         "non-negative")
    return out


def _workers(args: argparse.Namespace) -> int:
    """``--workers`` of ``targets`` and ``campaign run``: as given, or one per core, at most 4
    (each worker compiles the loop and holds 1-3 GB)."""
    return min(os.cpu_count() or 1, 4) if args.workers is None else args.workers


def _cmd_targets(args: argparse.Namespace) -> int:
    seeds = _seeds(args.seeds)
    controllers = _controllers(args.controller, "targets")
    names = list(SCENARIOS) if args.scenarios == "all" else [
        n.strip() for n in args.scenarios.split(",") if n.strip()]
    bad = [n for n in names if n not in SCENARIOS]
    if bad or not names:
        raise SystemExit(f"tandemarm targets: --scenarios {args.scenarios!r}: unknown "
                         f"{bad or 'none'}; allowed {', '.join(SCENARIOS)} (comma-separated) "
                         "or all")
    params = load_params(args.config)
    require_flyable(params)  # an impossible trim stops here, not after minutes
    designs = _wbc_designs(args, params, controllers, "targets")
    command = (f"tandemarm targets --seeds {args.seeds} --controller {args.controller}"
               + (f" --scenarios {args.scenarios}" if args.scenarios != "all" else "")
               + "".join(f" --wbc-gain {g}" for g in (args.wbc_gain or []))
               + (" --robustness" if args.robustness else ""))
    # --out is not a file: checked by the parser
    workers = _workers(args)
    stages.targets(params, Path(args.out), seeds, controllers, names=names,
                   corners=args.robustness, designs=designs, workers=workers,
                   config=args.config, command=command)
    return 0


def _cmd_campaign_run(args: argparse.Namespace) -> int:
    from tandemarm.campaign.runner import run_campaign  # lazy: Dask, only for campaigns
    from tandemarm.campaign.schema import BATCH_SIZE
    from tandemarm.campaign.spec import load_campaign

    campaign = load_campaign(args.spec)
    require_flyable(campaign.nominal)  # an impossible nominal trim stops here
    out = args.out or str(Path("out") / f"campaign-{Path(args.spec).stem}")
    workers = _workers(args)
    res = run_campaign(campaign, out, workers=workers, scheduler=args.scheduler,
                       batch_size=args.batch or BATCH_SIZE,
                       progress=lambda s: print(s, flush=True))
    if res.complete:
        print(f"summarize it: tandemarm campaign summarize {out}", flush=True)
    return status.OK


def _cmd_campaign_summarize(args: argparse.Namespace) -> int:
    from tandemarm.campaign.summary import summarize  # lazy: matplotlib, SciPy's stats

    res = summarize(args.dir, figures=not args.no_figures)
    if args.brief is not None:
        from tandemarm.campaign.summary import brief_table

        names = [n.strip() for n in args.brief.split(",") if n.strip()] or None
        print("\n".join(brief_table(res.tables, names)), flush=True)
    else:
        print(res.text, flush=True)
        for f in res.figures:
            print(f"wrote {f}", flush=True)
    if args.report:
        _write_report(Path(args.dir))
    return status.OK


def _cmd_reproduce(args: argparse.Namespace) -> int:
    if args.jobs is not None and args.jobs < 1:
        raise SystemExit(f"tandemarm reproduce: --jobs {args.jobs}: must be 1 or more")
    return reproduce(args.config, args.out, jobs=args.jobs)


def _non_negative_int(text: str) -> int:
    """A non-negative integer (``--seed``: NumPy's generators refuse negative seeds;
    ``--workers``)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}"
                                         ) from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {v}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be 1 or more, got {v}")
    return v


def _out_dir(text: str) -> str:
    """``--out`` of a command that writes a folder: refused at once if it names a file."""
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file; give a directory")
    return text


def _out_file(text: str) -> str:
    """``--out`` of a command that writes one file: refused at once if it names a folder."""
    if Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name")
    return text


def _flight_options(p: argparse.ArgumentParser, out: str) -> None:
    """``--wbc-gain``, ``--config`` and ``--out`` of the commands that fly scenarios."""
    p.add_argument("--wbc-gain", action="append", metavar="KEY=VALUE",
                   help="override a gain of the whole-body controller (control.wbc.WbcGains; "
                        "repeatable), e.g. heading_into_wind=true")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default=out, type=_out_dir, help=f"output directory (default {out})")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tandemarm", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true",
                    help="show the full traceback of an error instead of its one line")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, helptext, fn in (
            ("trim", "hover trim of the nonlinear model", _cmd_trim),
            ("linearize", "hover Jacobians A, B (eqs 16-17) and eigenvalues", _cmd_linearize)):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
        p.add_argument("--posture", help="arm joint angles q1,q2,q3 in degrees (default 0,90,0)")
        p.add_argument("--payload", type=float, default=0.0, help="grasped mass [kg] (0..0.5)")
        p.add_argument("--json", action="store_true", help="print JSON instead of tables")
        p.set_defaults(fn=fn)
    p = sub.add_parser("audit", help="checks of the printed matrices, our model against "
                                     "eq. (19), grey-box calibration")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out/audit", type=_out_dir,
                   help="output directory (default: out/audit)")
    p.add_argument("--no-calibrate", action="store_true", help="skip the grey-box fit")
    p.set_defaults(fn=_cmd_audit)
    p = sub.add_parser("design", help="structured H-inf inner loop (eqs 21-27) for a model")
    p.add_argument("--model", choices=("published", "ours", "calibrated"), default="published",
                   help="plant: eq. (19) as printed, our hover Jacobian, or ours calibrated")
    p.add_argument("--config", help="TOML parameter file (for --model ours/calibrated)")
    p.add_argument("--starts", type=_positive_int, default=10, help="optimizer starts (default 10)")
    p.add_argument("--seed", type=_non_negative_int, default=0)
    p.add_argument("--out", default="out/controller.json", type=_out_file,
                   help="controller file to write")
    p.set_defaults(fn=_cmd_design)
    p = sub.add_parser("design-wbc", help="tandemarm's whole-body controller: design and "
                                          "stability margins of the sampled loop")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--both-models", action="store_true",
                   help="margins on the one-sided hover Jacobian too (default: the "
                        "central-difference design model only)")
    p.add_argument("--out", default="out/controller_wbc.json", type=_out_file, help="file to write")
    p.set_defaults(fn=_cmd_design_wbc)
    p = sub.add_parser("reproduce", help="the main job: trims, audit, both designs and the "
                                         "section-4 scenarios, to files")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--out", default="out", type=_out_dir, help="output directory (default: out/)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: one per core, at most 3; 1 runs every "
                        "stage in this process)")
    p.set_defaults(fn=_cmd_reproduce)
    p = sub.add_parser("identify", help="closed-loop frequency-domain identification of the "
                                        "hover model on simulated flight tests (eqs 18-20)")
    p.add_argument("--config", help="TOML parameter file (merged over the defaults)")
    p.add_argument("--seed", type=_non_negative_int, default=0,
                   help="sensor-noise seed (default 0)")
    p.add_argument("--out", default="out/identify", type=_out_dir,
                   help="output directory (default: out/identify)")
    p.set_defaults(fn=_cmd_identify)
    p = sub.add_parser("scenario", help="closed-loop simulation of the paper's section 4 "
                                        "(scenarios 1, 2, 3.1-3.3)")
    p.add_argument("names", nargs="+", metavar="NAME",
                   help="scenario(s): 1, 2, 3.1, 3.2, 3.3 or all")
    p.add_argument("--controller", default="all",
                   help="controllers, comma-separated: bc (H-inf + PD), ac (+ L1), ac-rt (AC "
                        "with the PD retuned for the L1 filter), wbc (tandemarm's whole-body "
                        "controller); both = bc,ac; all (default)")
    p.add_argument("--gains", choices=("ours", "paper"), default="ours",
                   help="gains designed on our model (default) or the printed ones (eq. 28)")
    p.add_argument("--seed", type=_non_negative_int, default=0,
                   help="seed of random motions, gusts, noise")
    p.add_argument("--noise", action="store_true", help="add sensor noise (params.sensor)")
    p.add_argument("--delay", action="store_true",
                   help="add the sensor latency params.sensor.delay")
    p.add_argument("--plain-l1", action="store_true",
                   help="the AC's L1 predictor as printed (eqs 29-56), without the actuators' "
                        "clipping as a known input")
    p.add_argument("--gust", choices=("light", "moderate", "severe"), default="light",
                   help="Dryden severity in scenario 3.3 (default light)")
    p.add_argument("--report", action="store_true",
                   help="also write the HTML report OUT/report.html (tandemarm report)")
    _flight_options(p, "out/scenarios")
    p.set_defaults(fn=_cmd_scenario)
    p = sub.add_parser("targets", help="the whole-body controller's targets over seeds (and "
                                       "model errors), every scenario, sensor noise on")
    p.add_argument("--seeds", default="0:20", help="seeds: A:B (A..B-1), A-B or a list "
                                                   "(default 0:20)")
    p.add_argument("--controller", default="all",
                   help="controllers as for `tandemarm scenario` (default all)")
    p.add_argument("--robustness", action="store_true",
                   help="also fly the whole-body controller on every corner of mass, inertia "
                        "±10 %% and k_t, k_duct ±20 %% (seed 0)")
    p.add_argument("--scenarios", default="all",
                   help="scenarios to fly, comma-separated (default all)")
    p.add_argument("--workers", type=_non_negative_int, default=None,
                   help="worker processes of the local Dask cluster the campaigns fly on "
                        "(default: one per core, at most 4; 0: fly in this process)")
    _flight_options(p, "out/targets")
    p.set_defaults(fn=_cmd_targets)
    p = sub.add_parser("campaign", help="Monte Carlo campaigns: a mission flown over drawn "
                                        "uncertainties, batched, on Dask, resumable")
    csub = p.add_subparsers(dest="campaign_cmd", required=True)
    q = csub.add_parser("run", help="fly every missing run of a campaign specification (TOML)")
    q.add_argument("spec", help="campaign specification (TOML; examples/ has some)")
    q.add_argument("--out", type=_out_dir, default=None,
                   help="campaign directory (default out/campaign-<spec name>); an existing "
                        "one of the same specification is resumed")
    q.add_argument("--workers", type=_non_negative_int, default=None,
                   help="worker processes of the local Dask cluster (default: one per core, "
                        "at most 4: each compiles the loop and holds 1-3 GB; 0: fly in this "
                        "process, one lane per core and one more; on 2 cores two workers flew "
                        "scenario-2 campaigns 8-12 %% faster once compiled, "
                        "docs/simulation.md 'Throughput')")
    q.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://HOST:PORT) instead of a "
                        "local cluster")
    q.add_argument("--batch", type=_positive_int, default=None,
                   help="runs per compiled batch (default: tandemarm.campaign.schema."
                        "BATCH_SIZE)")
    q.set_defaults(fn=_cmd_campaign_run)
    q = csub.add_parser("summarize", help="tables and figures of a campaign directory")
    q.add_argument("dir", help="campaign directory (what `campaign run` wrote)")
    q.add_argument("--no-figures", action="store_true", help="tables only")
    q.add_argument("--brief", nargs="?", const="", default=None, metavar="METRICS",
                   help="print only a compact table: loss rate and, per metric "
                        "(comma-separated; default the mission's primary), the median with "
                        "its 95 %% interval and the worst run")
    q.add_argument("--report", action="store_true",
                   help="also write the HTML report DIR/report.html (tandemarm report)")
    q.set_defaults(fn=_cmd_campaign_summarize)
    p = sub.add_parser("report", help="one self-contained HTML page of an output folder: "
                                      "interactive plots, a 3-D replay of every run")
    p.add_argument("dir", help="output folder of reproduce, scenario or a campaign; the "
                               "report is written to DIR/report.html")
    p.set_defaults(fn=_cmd_report)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tandemarm`` command."""
    args = _parser().parse_args(argv)
    enable_compilation_cache()
    try:
        xla.threads()  # a bad TANDEMARM_THREADS fails here, before any design or compilation
        return args.fn(args)
    except BrokenPipeError:  # the reader stopped reading (`tandemarm trim --json | head`)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return status.OK
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"tandemarm {args.cmd}: interrupted (exit status {status.INTERRUPTED})",
              file=sys.stderr)
        return status.INTERRUPTED
    except SimulationDiverged as exc:
        if args.debug:
            raise
        print(f"tandemarm {args.cmd}: {exc} (exit status {status.LOST})", file=sys.stderr)
        return status.LOST
    except (ParameterError, TrimError, UnreachableError, ValueError, OSError) as exc:
        # one line for the user (the what, the field and the allowed range are in the
        # message); --debug shows where
        if args.debug:
            raise
        what = "" if isinstance(exc, ParameterError | TrimError | UnreachableError
                                ) else f"{type(exc).__name__}: "
        print(f"tandemarm {args.cmd}: error: {what}{exc}", file=sys.stderr)
        return status.BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
