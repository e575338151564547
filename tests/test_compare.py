"""tandemarm.compare: two small output trees, equal to the tolerance or not, and the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from matplotlib.figure import Figure
from PIL import Image

from tandemarm.compare import DEFAULT_IGNORED_KEYS, compare_trees, main

METRICS = {"gamma": 1.0322665629659, "poles": [-1.5, -0.25], "rmse": {"x": 0.23, "psi": None},
           "margins": [{"channel": "u_alt", "pm_deg": "inf", "gm_lower_db": "-inf"}],
           "stable": True, "source": "ours", "time_s": 62.6, "nested": {"seconds": 2.1}}
MD = ("# Report\n\n| run | x | psi |\n|---|---|---|\n| BC | 0.1673 | 23.7460 |\n\n"
      "150 model evaluations (trim + linearisation each), 2.2 s; cost 26.83 -> 0.4248.\n")


def _figure(path: Path) -> None:
    fig = Figure(figsize=(1, 1), dpi=20)  # no pyplot: no global state, no GUI backend
    fig.add_subplot().plot([0, 1], [0, 1])
    fig.savefig(path)


def _table() -> pa.Table:
    t = np.arange(6) * 0.01
    return pa.table({"run": pa.array(["a"] * 3 + ["b"] * 3).dictionary_encode(),
                     "sample": pa.array(np.arange(6) % 3, pa.int64()),
                     "t": t, "x_m": pa.array(np.sin(t), mask=np.arange(6) == 5),
                     "ok": [True] * 6})


def _tree(root: Path) -> Path:
    """A small tree like `tandemarm reproduce`'s."""
    (root / "scenarios" / "figures").mkdir(parents=True)
    (root / "logs").mkdir()
    (root / "controller_ours.json").write_text(json.dumps(METRICS, indent=2))
    (root / "scenarios" / "scenarios.md").write_text(MD)
    pq.write_table(_table(), root / "scenarios" / "scenario_1.parquet")
    _figure(root / "scenarios" / "figures" / "fig16.png")
    (root / "scenarios" / "notes.bin").write_bytes(b"\x00\x01\x02")
    (root / "logs" / "times.json").write_text(json.dumps({"total_s": 1.0}))
    (root / "manifest.json").write_text(json.dumps({"finished_unix_s": 1.0}))
    return root


@pytest.fixture
def trees(tmp_path: Path) -> tuple[Path, Path]:
    return _tree(tmp_path / "old"), _tree(tmp_path / "new")


def _json(path: Path, **changes) -> None:
    d = {**METRICS, **changes}
    path.write_text(json.dumps(d, indent=2))


def test_identical_trees_are_equal(trees):
    old, new = trees
    res = compare_trees(old, new)
    assert res.ok, res.render()
    assert sorted(res.ignored) == ["logs/times.json", "manifest.json"]
    assert {f.kind for f in res.files} == {"json", "text", "parquet", "png", "bytes"}
    assert "result: EQUAL" in res.render()


def test_ignored_and_timing_differences_pass(trees):
    old, new = trees
    (new / "logs" / "times.json").write_text(json.dumps({"total_s": 99.0}))
    (new / "logs" / "extra.log").write_text("only here")
    (new / "manifest.json").write_text("{}")
    (new / "scenarios" / ".metrics_1.json.123.abcd.tmp").write_text("half")
    _json(new / "controller_ours.json", time_s=1.0, nested={"seconds": 9.9})
    (new / "scenarios" / "scenarios.md").write_text(MD.replace("2.2 s;", "31.7 s;"))
    _figure(new / "scenarios" / "figures" / "fig16.png")  # rewritten: same pixels
    assert {"time_s", "seconds"} <= DEFAULT_IGNORED_KEYS
    res = compare_trees(old, new)
    assert res.ok, res.render()


def test_nonfinite_encodings_and_small_differences(trees):
    old, new = trees
    # NaN as null in old, as "nan" in new; +-inf as bare tokens; 1e-12 relative: passes
    _json(new / "controller_ours.json", gamma=METRICS["gamma"] * (1 + 1e-12),
          rmse={"x": 0.23, "psi": "nan"},
          margins=[{"channel": "u_alt", "pm_deg": math.inf, "gm_lower_db": "-Infinity"}])
    assert "Infinity" in (new / "controller_ours.json").read_text()
    assert compare_trees(old, new).ok


def test_tuple_keys_joined_differently(trees):
    old, new = trees
    _json(old / "controller_ours.json", norms={"u|u_lat": 0.5, "x": 1.0})
    _json(new / "controller_ours.json", norms={"u/u_lat": 0.5, "x": 1.0})
    assert compare_trees(old, new).ok
    _json(new / "controller_ours.json", norms={"u/u_lon": 0.5, "x": 1.0})
    assert not compare_trees(old, new).ok


def test_json_difference_fails_and_is_named(trees):
    old, new = trees
    _json(new / "controller_ours.json", gamma=METRICS["gamma"] * (1 + 1e-6),
          rmse={"x": 0.23, "psi": 1.0}, source="theirs")
    res = compare_trees(old, new)
    assert not res.ok
    (f,) = res.differing
    assert f.path == "controller_ours.json" and f.n_differences == 3
    assert f.max_rel == math.inf  # NaN against 1.0
    where = {d.where for d in f.differences}
    assert where == {"gamma", "rmse.psi", "source"}
    text = res.render()
    assert "DIFFERENT: controller_ours.json" in text and "gamma" in text
    assert "... and 2 more" in res.render(max_diffs=1)
    gamma = next(d for d in f.differences if d.where == "gamma")
    assert gamma.rel == pytest.approx(1e-6, rel=1e-3)
    # a looser tolerance lets the 1e-6 through, not the others
    assert compare_trees(old, new, rtol=1e-5).differing[0].n_differences == 2


def test_markdown_number_changed(trees):
    old, new = trees
    (new / "scenarios" / "scenarios.md").write_text(MD.replace("0.1673", "0.1674"))
    res = compare_trees(old, new)
    (f,) = res.differing
    assert f.path == "scenarios/scenarios.md" and f.kind == "text"
    (d,) = f.differences
    assert d.where == "line 5, number 1" and (d.old, d.new) == ("0.1673", "0.1674")
    assert "scenarios/scenarios.md" in res.render()
    # text changed around the numbers, and a line added
    (new / "scenarios" / "scenarios.md").write_text(MD.replace("BC", "AC") + "more\n")
    f = compare_trees(old, new).differing[0]
    assert [d.note for d in f.differences] == ["text differs", "line only in new"]


def test_parquet_value_changed(trees):
    old, new = trees
    t = _table()
    x = t.column("x_m").to_numpy(zero_copy_only=False).copy()
    x[2] *= 1 + 1e-6
    x[4] = np.nan  # null (row 5) stays null; a NaN where old had a number
    t = t.set_column(t.column_names.index("x_m"), "x_m", pa.array(x, mask=np.arange(6) == 5))
    pq.write_table(t, new / "scenarios" / "scenario_1.parquet")
    res = compare_trees(old, new)
    (f,) = res.differing
    assert f.kind == "parquet" and f.n_differences == 2
    (d,) = f.differences
    assert d.where == "column x_m" and d.rel == math.inf
    assert "2 of 6 rows differ, first at row 2, run 'a', sample 2" in d.note
    # a column missing
    pq.write_table(t.drop_columns(["ok"]), new / "scenarios" / "scenario_1.parquet")
    f = compare_trees(old, new).differing[0]
    assert f.differences[0].note == "columns only in old"


def test_npz_records_compared_by_array(trees):
    """Flight records (.npz): arrays by name, floats to the tolerance, NaN equal to NaN."""
    old, new = trees
    t = np.linspace(0.0, 1.0, 7)
    y = np.outer(t, [1.0, -2.0, np.nan])
    for root in (old, new):
        np.savez(root / "rec.npz", t=t, y=y, n=np.arange(3))
    np.savez(new / "rec.npz", t=t * (1 + 1e-13), y=y, n=np.arange(3))
    res = compare_trees(old, new)
    assert res.ok, res.render()
    assert next(f for f in res.files if f.path == "rec.npz").kind == "npz"
    y2 = y.copy()
    y2[3, 1] *= 1 + 1e-6
    np.savez(new / "rec.npz", t=t, y=y2, n=np.arange(3))
    (f,) = compare_trees(old, new).differing
    (d,) = f.differences
    assert d.where == "array y[3, 1]" and d.rel == pytest.approx(1e-6, rel=1e-3)
    assert d.note == "1 of 21 entries differ"
    np.savez(new / "rec.npz", t=t[:-1], y=y, m=np.arange(3))
    notes = {d.where: d.note for d in compare_trees(old, new).differing[0].differences}
    assert notes["array n"] == "array only in old" and notes["array m"] == "array only in new"
    assert notes["array t"].startswith("shapes or types differ")


def test_png_pixel_changed(trees):
    old, new = trees
    path = new / "scenarios" / "figures" / "fig16.png"
    with Image.open(path) as im:
        px = np.asarray(im.convert("RGBA")).copy()
    px[3, 4] = [255 - px[3, 4, 0], 0, 0, 255]
    Image.fromarray(px).save(path)
    res = compare_trees(old, new)
    (f,) = res.differing
    assert f.kind == "png" and f.n_differences == 1
    assert "1 of 400 pixels" in f.differences[0].note
    assert "(row 3, column 4)" in f.differences[0].note
    assert "scenarios/figures/fig16.png" in res.render()


def test_missing_and_extra_files(trees):
    old, new = trees
    (new / "scenarios" / "notes.bin").unlink()
    (new / "trim.json").write_text("[]")
    res = compare_trees(old, new)
    assert not res.ok
    status = {f.path: f.status for f in res.differing}
    assert status == {"scenarios/notes.bin": "only in old", "trim.json": "only in new"}
    text = res.render()
    assert "ONLY IN OLD: scenarios/notes.bin" in text and "ONLY IN NEW: trim.json" in text


def test_other_files_bytes_and_unreadable_json(trees):
    old, new = trees
    (new / "scenarios" / "notes.bin").write_bytes(b"\x00\x01\x03")
    (old / "broken.json").write_text("{not json")
    (new / "broken.json").write_text("{not json")
    res = compare_trees(old, new)
    (f,) = res.differing
    assert f.path == "scenarios/notes.bin" and "first difference at byte 2" in \
        f.differences[0].note
    (new / "broken.json").write_text("{not json!")
    f = next(f for f in compare_trees(old, new).differing if f.path == "broken.json")
    assert "not readable as json" in f.differences[0].note


def test_main_exit_status(trees, tmp_path, capsys):
    old, new = trees
    assert main([str(old), str(new)]) == 0
    assert "result: EQUAL" in capsys.readouterr().out
    (new / "scenarios" / "scenarios.md").write_text(MD.replace("23.7460", "23.7461"))
    assert main([str(old), str(new)]) == 1
    assert "DIFFERENT: scenarios/scenarios.md" in capsys.readouterr().out
    assert main([str(old), str(new), "--rtol", "1e-3"]) == 0
    capsys.readouterr()
    assert main([str(old), str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nowhere" in err and "no such folder" in err
    assert main([str(old), str(new), "--rtol", "-1"]) == 2
    assert main([str(old)]) == 2  # usage error


def test_output_folder_in_text_paths(trees):
    old, new = trees
    md = MD + "\n- `{}/scenarios/figures/fig16.png`\n"
    (old / "scenarios" / "scenarios.md").write_text(md.format(old))
    (new / "scenarios" / "scenarios.md").write_text(md.format("out"))
    assert compare_trees(old, new).ok  # the folder differs, the file below it agrees
    (new / "scenarios" / "scenarios.md").write_text(md.format("out").replace("fig16", "fig17"))
    (d,) = compare_trees(old, new).differing[0].differences
    assert d.note == "text differs"  # fig17.png is no file of the tree
