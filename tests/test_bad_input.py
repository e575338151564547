"""Bad input as a new user gives it (issue 14): every case ends in one clear line on stderr
that names the field or the argument, and exit status 2; no traceback.

Parameter files go through ``tandemarm trim --config`` (the cheapest command that loads
them); command lines through :func:`tandemarm.cli.main` in-process. Each case asserts the
exit status and a fragment of the message that names what is wrong.
"""

from __future__ import annotations

import pytest

from tandemarm.cli import main

# (id, TOML text or bytes, a fragment the message must contain)
BAD_FILES = [
    ("group-scalar", "vehicle = 5\n", "[vehicle] must be a table"),
    ("group-array", "env = [1, 2]\n", "[env] must be a table"),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\xff\xfe", "not a text file"),
    ("toml-syntax", "[vehicle\nmass = 4\n", "not valid TOML"),
    ("toml-duplicate-key", "[vehicle]\nmass = 4\nmass = 5\n", "not valid TOML"),
    ("unknown-group", "[vehicel]\nmass = 4\n", "unknown parameter group"),
    ("unknown-key", "[vehicle]\nmas = 4\n", "vehicle.mas"),
    ("mass-negative", "[vehicle]\nmass = -1.0\n", "vehicle.mass"),
    ("mass-zero", "[vehicle]\nmass = 0.0\n", "vehicle.mass"),
    ("mass-string", '[vehicle]\nmass = "heavy"\n', "vehicle.mass"),
    ("mass-bool", "[vehicle]\nmass = true\n", "vehicle.mass"),
    ("mass-nan", "[vehicle]\nmass = nan\n", "vehicle.mass"),
    ("mass-inf", "[vehicle]\nmass = inf\n", "vehicle.mass"),
    ("mass-table", "[vehicle.mass]\nvalue = 4\n", "vehicle.mass"),
    ("inertia-asymmetric", "[vehicle]\ninertia = [[0.1, 0.01, 0], [0, 0.1, 0], [0, 0, 0.2]]\n",
     "vehicle.inertia"),
    ("inertia-indefinite", "[vehicle]\ninertia = [[0.1, 0.2, 0], [0.2, 0.1, 0], [0, 0, 0.2]]\n",
     "vehicle.inertia"),
    ("inertia-shape", "[vehicle]\ninertia = [0.1, 0.1, 0.2]\n", "vehicle.inertia"),
    ("g-zero", "[env]\ng = 0.0\n", "env.g"),
    ("g-negative", "[env]\ng = -9.81\n", "env.g"),
    ("g-huge", "[env]\ng = 100.0\n", "env.g"),
    ("rho-zero", "[env]\nrho = 0.0\n", "env.rho"),
    ("rotor-no-pitch", "[rotor]\ntheta0_deg = 0.0\ntheta_rw_deg = 0.0\n",
     "rotors cannot carry the weight"),
    ("rotor-radians-for-degrees", "[rotor]\ntheta0 = 0.6\n", "rotor.theta0"),
    ("rotor-blades-zero", "[rotor]\nn_blades = 0\n", "rotor.n_blades"),
    ("rotor-blades-fraction", "[rotor]\nn_blades = 2.5\n", "rotor.n_blades"),
    ("rotor-lift-slope-zero", "[rotor]\nlift_slope = 0.0\n", "rotor.lift_slope"),
    ("rotor-drag-large", "[rotor]\ndrag_coefficient = 1.0\n", "rotor.drag_coefficient"),
    ("vane-count", "[vane]\ncount = 9\n", "vane.count"),
    ("vane-stall-negative", "[vane]\nstall_deg = -5.0\n", "vane.stall"),
    ("duct-clearance", "[duct]\ntip_clearance = 0.2\n", "tip_clearance"),
    ("duct-hub-axes", '[duct]\nhub_moment_axes = "other"\n', "duct.hub_moment_axes"),
    ("duct-momentum-model", '[duct]\nmomentum_model = "x"\n', "duct.momentum_model"),
    ("duct-x-length", "[duct]\nx = [0.32]\n", "duct.x"),
    ("mixer-omega-order", "[mixer]\nomega_min = 900.0\nomega_max = 800.0\n", "omega_min"),
    ("mixer-delta-max-zero", "[mixer]\ndelta_max_deg = 0.0\n", "mixer.delta_max"),
    ("arm-limits-reversed", "[arm]\nq_min_deg = [90.0, 0.0, -150.0]\n"
     "q_max_deg = [-90.0, 150.0, 0.0]\n", "joint 1 limits reversed"),
    ("arm-q0-outside", "[arm]\nq0_deg = [0.0, 170.0, 0.0]\n", "arm.q0[1]"),
    ("arm-link-mass-length", "[arm]\nlink_mass = [0.3, 0.35]\n", "arm.link_mass"),
    ("arm-link-mass-zero", "[arm]\nlink_mass = [0.0, 0.35, 0.25]\n", "arm.link_mass"),
    ("arm-payload-negative", "[arm]\npayload_max = -0.1\n", "arm.payload_max"),
    ("arm-twins", "[arm]\nq_min_deg = [-90.0, 0.0, -150.0]\nq_min = [-1.0, 0.0, -2.0]\n",
     "arm.q_min"),
    ("joint-torque-zero", "[joint]\ntorque_max = 0.0\n", "joint.torque_max"),
    ("sensor-sample-time-zero", "[sensor]\nsample_time = 0.0\n", "sensor.sample_time"),
    ("sensor-noise-negative", "[sensor]\nposition_noise = -0.01\n", "sensor.position_noise"),
    ("fuselage-drag-negative", "[fuselage]\ndrag_area = [-0.03, 0.1, 0.1]\n",
     "fuselage.drag_area"),
]


@pytest.mark.parametrize(("text", "match"), [c[1:] for c in BAD_FILES],
                         ids=[c[0] for c in BAD_FILES])
def test_bad_parameter_file_is_one_clear_line(tmp_path, capsys, text, match):
    f = tmp_path / "bad.toml"
    (f.write_bytes if isinstance(text, bytes) else f.write_text)(text)
    assert main(["trim", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err, err
    assert err.count("\n") == 0 and "Traceback" not in err, err


def test_enough_bad_files():
    assert len(BAD_FILES) >= 40


def test_config_that_is_a_directory_or_missing(tmp_path, capsys):
    assert main(["trim", "--config", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["trim", "--config", str(tmp_path / "none.toml")]) == 2
    assert "not found" in capsys.readouterr().err


# command lines: (id, argv, a fragment of the message) — argparse's own errors and the
# commands' checks, every one before any work
BAD_ARGS = [
    ("scenario-seed-negative", ["scenario", "2", "--seed", "-1"], "--seed"),
    ("scenario-seed-text", ["scenario", "2", "--seed", "x"], "--seed"),
    ("identify-seed-negative", ["identify", "--seed", "-1"], "--seed"),
    ("design-seed-negative", ["design", "--seed", "-3"], "--seed"),
    ("design-starts-zero", ["design", "--starts", "0"], "--starts"),
    ("design-model", ["design", "--model", "mine"], "--model"),
    ("scenario-unknown", ["scenario", "9"], "unknown scenario"),
    ("scenario-none", ["scenario"], "NAME"),
    ("scenario-controller", ["scenario", "1", "--controller", "lqr"], "--controller"),
    ("scenario-gust", ["scenario", "3.3", "--gust", "storm"], "--gust"),
    ("scenario-gains", ["scenario", "1", "--gains", "mine"], "--gains"),
    ("scenario-wbc-gain", ["scenario", "1", "--wbc-gain", "speed=1"], "--wbc-gain"),
    ("trim-posture-short", ["trim", "--posture", "0,90"], "three angles"),
    ("trim-posture-text", ["trim", "--posture", "a,b,c"], "three angles"),
    ("trim-posture-limits", ["trim", "--posture", "0,999,0"], "joint 2 at 999 deg outside"),
    ("trim-payload-negative", ["trim", "--payload", "-0.1"], "payload"),
    ("trim-payload-heavy", ["trim", "--payload", "2"], "payload"),
    ("linearize-posture", ["linearize", "--posture", "0,90,0,0"], "three angles"),
    ("reproduce-jobs-zero", ["reproduce", "--jobs", "0"], "--jobs 0"),
    ("targets-seeds", ["targets", "--seeds", "3:1"], "--seeds"),
    ("targets-scenarios", ["targets", "--scenarios", "7"], "--scenarios"),
    ("unknown-command", ["fly"], "invalid choice"),
    ("unknown-option", ["trim", "--speed", "3"], "unrecognized arguments"),
    ("audit-config-missing", ["audit", "--no-calibrate", "--config", "/nonexistent.toml"],
     "not found"),
    ("trim-config-missing", ["trim", "--config", "/nonexistent.toml"], "not found"),
    ("reproduce-out-proc", ["reproduce", "--jobs", "1", "--out", "/proc/tandemarm-x"],
     "/proc/tandemarm-x"),
]


@pytest.mark.parametrize(("argv", "match"), [c[1:] for c in BAD_ARGS],
                         ids=[c[0] for c in BAD_ARGS])
def test_bad_command_line_is_one_clear_line(capsys, argv, match):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse and the commands' own checks
        code = e.code if isinstance(e.code, int) else 2
        msg = "" if isinstance(e.code, int) else str(e.code)
    else:
        msg = ""
    err = msg + capsys.readouterr().err
    assert code == 2, (argv, code, err)
    assert match in err, (argv, err)
    assert "Traceback" not in err, err


def test_enough_bad_command_lines():
    assert len(BAD_ARGS) >= 25


def test_debug_shows_the_traceback(tmp_path):
    from tandemarm.params import ParameterError

    f = tmp_path / "bad.toml"
    f.write_text("[env]\ng = 0.0\n")
    with pytest.raises(ParameterError, match=r"env\.g"):
        main(["--debug", "trim", "--config", str(f)])


@pytest.mark.parametrize("argv", [["scenario", "1"], ["design-wbc"], ["targets", "--seeds", "0"],
                                  ["design", "--model", "ours", "--starts", "1"], ["identify"],
                                  ["reproduce"]])
def test_a_vehicle_that_cannot_hover_within_its_limits_is_refused_before_the_work(
        tmp_path, capsys, argv):
    """Rotor speeds capped below the hover speed: every command that designs or flies stops
    at the trim with one line naming the exceeded limit and the fields to check, exit 2
    (``tandemarm trim`` reports such a trim instead)."""
    cfg = tmp_path / "slow_rotors.toml"
    cfg.write_text("[mixer]\nomega_max = 300.0\nomega_min = 100.0\n")
    out = tmp_path / "out"
    assert main([*argv, "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "exceeds the actuator limits" in err and "rpm outside" in err, err
    assert "mixer.omega_min/omega_max" in err
    assert not (out / "scenarios").exists() and not list(tmp_path.glob("out/*.json"))
    assert main(["trim", "--config", str(cfg), "--json"]) == 0  # reported, not refused



def test_a_bad_thread_count_is_refused_before_the_work(capsys, monkeypatch, tmp_path):
    """TANDEMARM_THREADS (runs of a batch flown at once) is checked before any design or
    compilation: one line naming it and the allowed range, exit status 2."""
    monkeypatch.setenv("TANDEMARM_THREADS", "0")
    code = main(["scenario", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "TANDEMARM_THREADS='0'" in err and "1 … 1024" in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
