"""The `tandemarm` command line: each subcommand runs and writes what it says."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tandemarm.cli import main


@pytest.mark.slow
def test_trim_json(capsys):
    assert main(["trim", "--posture", "0,90,0", "--payload", "0.1", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["residual"] < 1e-9
    rpm = list(rec["rotor_speed_rpm"].values())
    assert 1000 < min(rpm) <= max(rpm) < 8000
    thrust = sum(rec["duct_thrust_N"].values())
    assert thrust == pytest.approx(rec["weight_N"], rel=0.02)


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[duct]\nk_tt = 0.4\n")
    assert main(["trim", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "duct.k_tt" in err and "k_t" in err


def test_bad_posture_is_a_clear_error():
    with pytest.raises(SystemExit, match="three angles"):
        main(["trim", "--posture", "0,90"])


@pytest.mark.slow
def test_linearize_json(capsys):
    assert main(["linearize", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    A = np.array(rec["A"])
    assert A.shape == (9, 9) and np.array(rec["B"]).shape == (9, 4)
    ev = np.array(rec["eigenvalues_real"]) + 1j * np.array(rec["eigenvalues_imag"])
    np.testing.assert_allclose(np.sort(ev.real), np.sort(np.linalg.eigvals(A).real), atol=1e-9)


@pytest.mark.slow
def test_design_writes_a_controller_that_meets_what_it_reports(tmp_path, capsys):
    out = tmp_path / "ctl.json"
    assert main(["design", "--starts", "3", "--out", str(out)]) == 0
    assert out.with_suffix(".margins.png").stat().st_size > 10_000
    rec = json.loads(out.read_text())
    for k, v in rec["norms"].items():
        assert rec["constraints_met"][k] == (v < 1)
    Kb, Kf = np.array(rec["Kb"]), np.array(rec["Kf"])
    A, B = np.array(rec["A"]), np.array(rec["B"])
    C = np.zeros((4, 9))
    C[[0, 1, 2, 3], [0, 1, 2, 5]] = 1.0
    keep = [0, 1, 2, 3, 4, 5, 6, 7]  # ψ is closed by the outer loop
    Acl = (A - B @ (Kb + Kf @ C))[np.ix_(keep, keep)]
    assert np.linalg.eigvals(Acl).real.max() < 0
    for m in rec["margins"]:
        assert float(m["pm_deg"]) >= 45 and float(m["disk_gm_db"]) >= 6  # "inf" in JSON


def test_reproduce_rejects_zero_jobs(tmp_path):
    with pytest.raises(SystemExit, match="--jobs 0: must be 1 or more"):
        main(["reproduce", "--jobs", "0", "--out", str(tmp_path)])


@pytest.mark.parametrize("argv, match", [
    (["targets", "--seeds", "x"], "expected A:B, A-B or a comma list"),
    (["targets", "--seeds", "-1"], "all non-negative"),
    (["targets", "--controller", "lqr"], "unknown"),
    (["scenario", "1", "--controller", "bc,lqr"], "allowed: bc, ac"),
    (["targets", "--scenarios", "3.1,9"], r"--scenarios .*unknown \['9'\]; allowed 1, 2"),
    (["targets", "--wbc-gain", "nope=1"], "'nope=1': expected KEY=VALUE with KEY one of"),
    (["targets", "--wbc-gain", "heading_into_wind=maybe"], "expected true or false"),
    (["targets", "--wbc-gain", "pos_omega=1,2"], "expected 3 comma-separated numbers"),
    (["scenario", "1", "--controller", "bc", "--wbc-gain", "heading_gain=1"],
     "needs the wbc controller"),
])
def test_targets_and_controller_arguments_are_clear_errors(argv, match):
    with pytest.raises(SystemExit, match=match):
        main(argv)


def test_outputs_of_the_wrong_kind_are_refused_before_the_work(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("")
    for argv, match in ((["targets", "--out", str(f)], "is a file; give a directory"),
                        (["reproduce", "--out", str(f)], "is a file; give a directory"),
                        (["audit", "--no-calibrate", "--out", str(f)], "is a file"),
                        (["design-wbc", "--out", str(tmp_path)], "is a directory; give a file"),
                        (["design", "--out", str(tmp_path)], "is a directory; give a file")):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert "--out" in err and match in err, (argv, err)


def test_lost_runs_give_exit_status_3_and_are_named(capsys):
    """A flown run that lost control: exit status 3 (tandemarm.status.LOST), each lost run
    named on stderr; none lost: 0. lost_runs reads the metrics' limits."""
    from tandemarm import status
    from tandemarm.cli import _lost_status
    from tandemarm.sim.metrics import lost_runs

    ok = {"limits": {"lost_control": False, "lost_control_at_s": None}}
    bad = {"limits": {"lost_control": True, "lost_control_at_s": 9.19}}
    metrics = {"2": {"runs": {"random joints": {"bc": ok, "wbc": ok}}},
               "4": {"runs": {"push up": {"bc": ok}, "push side": {"bc": bad, "wbc": ok}}}}
    assert lost_runs(metrics) == [("4", "push side", "bc", 9.19)]
    assert _lost_status("scenario", metrics) == status.LOST == 3
    err = capsys.readouterr().err
    assert "1 run lost control" in err and "4 push side bc at 9.19 s" in err
    metrics["4"]["runs"]["push side"]["bc"] = ok
    assert _lost_status("scenario", metrics) == status.OK


def test_a_closed_pipe_is_not_an_error():
    """``tandemarm trim --json | head -1``: the reader stops reading; the command ends quietly
    with status 0 instead of printing a BrokenPipeError."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "tandemarm.cli", "trim", "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # no reader: the first write fails with EPIPE
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err.decode()
    assert b"Error" not in err and b"Traceback" not in err, err.decode()
