"""`tandemarm campaign` at its edges (issue 17): a bad specification and a directory of
another campaign are refused with the field or the reason named, before anything flies."""

from __future__ import annotations

import json

from tandemarm import status
from tandemarm.cli import main

GOOD = """
[campaign]
mission = "2"
controllers = ["bc"]
runs = 3
"""


def test_bad_spec_names_the_field(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(GOOD + '\n[uncertain."vehicle.mas"]\ndist = "uniform"\nlow = -1\nhigh = 1\n')
    assert main(["campaign", "run", str(p), "--out", str(tmp_path / "o")]) == status.BAD_INPUT
    err = capsys.readouterr().err
    assert "uncertain.'vehicle.mas'" in err and "not a parameter" in err
    assert not (tmp_path / "o").exists()  # nothing written


def test_other_campaign_directory_refused(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text(GOOD)
    d = tmp_path / "o"
    d.mkdir()
    (d / "campaign.json").write_text(json.dumps({"digest": "0" * 64, "batch_size": 16}))
    assert main(["campaign", "run", str(p), "--out", str(d)]) == status.BAD_INPUT
    assert "holds another campaign" in capsys.readouterr().err


def test_summarize_a_missing_directory(tmp_path, capsys):
    assert main(["campaign", "summarize", str(tmp_path / "none")]) == status.BAD_INPUT
    assert str(tmp_path / "none") in capsys.readouterr().err
