"""The one file policy (``tandemarm.files``): strict JSON, atomic writes, figures without
pyplot."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from tandemarm import files


def test_json_conventions():
    obj = {"nan": float("nan"), "inf": np.inf, "-inf": -np.float64("inf"),
           "arr": np.array([[1.0, np.nan], [np.inf, 2.0]]), "i": np.int64(3), "b": np.bool_(True),
           ("u", "u_lat"): 1.5, 7: "seven", "z": 1 + 2j,
           "zarr": np.array([1 + 1j, np.nan + 2j]), "t": (1, 2.5), "none": None}
    text = files.dumps(obj)
    back = json.loads(text)  # strict JSON: no bare NaN or Infinity anywhere
    assert "NaN" not in text and "Infinity" not in text
    assert back["nan"] is None and back["inf"] == "inf" and back["-inf"] == "-inf"
    assert back["arr"] == [[1.0, None], ["inf", 2.0]]
    assert back["i"] == 3 and isinstance(back["i"], int) and back["b"] is True
    assert back["u|u_lat"] == 1.5 and back["7"] == "seven"
    assert back["z"] == {"real": 1.0, "imag": 2.0}
    assert back["zarr"] == {"real": [1.0, None], "imag": [1.0, 2.0]}
    assert back["t"] == [1, 2.5] and back["none"] is None
    # numbers read back
    assert math.isnan(files.number(back["nan"]))
    assert files.number(back["inf"]) == math.inf and files.number(back["-inf"]) == -math.inf
    assert files.number(2) == 2.0


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "sub" / "a.json"
    files.write_json(target, {"x": 1})
    assert json.loads(target.read_text()) == {"x": 1}

    def boom(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        files.atomic_write(target, boom)
    assert json.loads(target.read_text()) == {"x": 1}  # the old file is intact
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.json"]  # no temporary


def test_figures_need_no_pyplot(tmp_path):
    import matplotlib

    backend = matplotlib.get_backend()
    fig = files.new_figure(2.0, 1.5, layout="constrained")
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    path = files.save_figure(fig, tmp_path / "f.png", dpi=50)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    assert Image.open(path).size == (100, 75)  # inches × dpi
    assert matplotlib.get_backend() == backend  # nothing switched globally
    if "matplotlib.pyplot" in sys.modules:  # and no figure left open in pyplot's registry
        assert not sys.modules["matplotlib.pyplot"].get_fignums()


def test_fixed_margins_place_the_grid_in_inches():
    from tandemarm.files import fixed_margins, new_figure

    fig = new_figure(10.0, 8.0)
    axes = fig.subplots(3, 2)
    fixed_margins(fig, left=1.0, right=0.5, top=0.8, bottom=0.6, wgap=1.2, hgap=0.4)
    w, h = 10.0, 8.0
    box = [[ax.get_position().bounds for ax in row] for row in axes]  # (x0, y0, dx, dy)
    assert box[0][0][0] * w == pytest.approx(1.0)  # left edge
    assert (box[0][1][0] + box[0][1][2]) * w == pytest.approx(w - 0.5)  # right edge
    assert (box[0][0][1] + box[0][0][3]) * h == pytest.approx(h - 0.8)  # top edge
    assert box[2][0][1] * h == pytest.approx(0.6)  # bottom edge
    assert (box[0][1][0] - box[0][0][0] - box[0][0][2]) * w == pytest.approx(1.2)  # column gap
    assert (box[0][0][1] - box[1][0][1] - box[1][0][3]) * h == pytest.approx(0.4)  # row gap
