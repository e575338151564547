"""``tandemarm targets`` as campaigns (issues 13 and 17): the campaigns it builds fly what the
targets mean, and the figures read off their rows are those read off the scenarios' metrics
(:func:`tandemarm.sim.targets.target_values`, the independent path through
:func:`tandemarm.sim.scenarios.run_scenarios`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tandemarm.campaign.targets import (
    MODERATE,
    corner_campaign,
    run_targets,
    seed_campaign,
    seed_ranges,
    values_from_rows,
)
from tandemarm.params import load_params, to_dict
from tandemarm.sim.targets import CORNERS, corner_params, target_values


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def test_seed_ranges():
    assert seed_ranges(range(0, 20)) == [(0, 20)]
    assert seed_ranges([5, 0, 1, 2, 7, 6, 9]) == [(0, 3), (5, 3), (9, 1)]
    assert seed_ranges([3, 3]) == [(3, 1)]


def test_corner_campaign_flies_every_corner_of_the_box():
    """The grid's 16 runs are the 16 vehicles of ``corner_params`` (each sign combination
    once), all on the same seed."""
    p = load_params()
    camp = corner_campaign("3.1", 0, ("wbc",), p)
    assert camp.runs == 2 ** len(CORNERS)
    seen = set()
    for i in range(camp.runs):
        d = camp.draw(i)
        assert (d.noise_seed, d.gust_seed, d.joint_seed) == (0, 0, 0)
        signs = {k: int(np.sign(v)) for k, v in d.values.items()}
        assert {abs(v) for k, v in d.values.items() if k in ("vehicle.mass",
                                                               "vehicle.inertia")} == {0.1}
        seen.add(tuple(sorted(signs.items())))
        got, want = dict(_flat(to_dict(camp.params_for(d)))), dict(_flat(to_dict(
            corner_params(p, signs))))
        assert got.keys() == want.keys()
        for k in want:
            if isinstance(want[k], str):
                assert got[k] == want[k], k
                continue
            np.testing.assert_allclose(np.asarray(got[k], float), np.asarray(want[k], float),
                                       rtol=1e-14, atol=0, err_msg=k)
    assert len(seen) == camp.runs


def test_seed_campaign_is_the_scenario_over_the_seeds():
    p = load_params()
    camp = seed_campaign(MODERATE, 4, 3, ("bc", "wbc"), p)
    assert (camp.mission, camp.gust, camp.noise, camp.runs) == ("3.3", "moderate", True, 3)
    assert [camp.draw(i).noise_seed for i in range(3)] == [4, 5, 6]
    assert seed_campaign("3.3", 0, 1, ("bc",), p).gust == "light"


def test_values_from_rows_counts_lost_missions_and_leaves_out_what_a_row_lacks():
    nan = math.nan

    def row(c, i, lost=False, error="", **m):
        return {"controller": c, "index": i, "lost": lost, "error": error, **m}

    rows = {
        "3.1": [row("wbc", 0, ee_max_m=0.005, ee_rms_m=0.002),
                row("wbc", 1, lost=True, ee_max_m=2.0, ee_rms_m=1.0),
                row("bc", 0, ee_max_m=0.6, ee_rms_m=0.3)],
        "3.3": [row("wbc", 0, lost=True, ee_max_m=3.0, ee_rms_m=1.0, gust_side_max_m_s=4.0),
                row("wbc", 1, error="TrimError: none", ee_max_m=nan, ee_rms_m=nan,
                    gust_side_max_m_s=nan)],
        MODERATE: [row("wbc", 0, lost=True, ee_max_m=9.0, ee_rms_m=5.0),
                   row("wbc", 1, ee_max_m=nan, ee_rms_m=1.0)],
    }
    v = values_from_rows(rows, "wbc")
    assert len(v) == 2
    assert v[0] == {"lost": 1.0, "3.1 max": 0.005, "3.1 rms": 0.002, "3.3 max": 3.0,
                    "3.3 rms": 1.0, "3.3 side gust": 4.0, "3.3 moderate lost": 1.0,
                    "3.3 moderate max": 9.0, "3.3 moderate rms": 5.0}
    # seed 1: 3.1 lost, 3.3 not flown (its figures left out), moderate's max NaN left out
    assert v[1] == {"lost": 1.0, "3.1 max": 2.0, "3.1 rms": 1.0, "3.3 moderate lost": 0.0,
                    "3.3 moderate rms": 1.0}
    assert values_from_rows(rows, "bc") == [{"lost": 0.0, "3.1 max": 0.6, "3.1 rms": 0.3}]


@pytest.mark.slow
def test_targets_from_campaigns_equal_those_of_the_scenarios(tmp_path):
    """Seeds 0 and 2 (two campaigns: a gap in the list), scenarios 1 and 3.1, the BC: every
    figure equals ``target_values`` of ``run_scenarios`` with that seed (another program: a
    batch, one vehicle per lane), to 1e-9; run again, nothing is flown (the campaigns resume
    complete)."""
    from tandemarm.sim.scenarios import run_scenarios

    p = load_params()
    res = run_targets([0, 2], ("bc",), p, tmp_path, names=["1", "3.1"], workers=0)
    assert res["seed_list"] == [0, 2] and res["errors"] == 0
    assert len(res["campaigns"]) == 4
    for k, seed in enumerate((0, 2)):
        m = run_scenarios(["1", "3.1"], p, controllers=("bc",), seed=seed, noise=True)
        want = target_values({n: r.metrics for n, r in m.items()}, "bc")
        got = res["seeds"]["bc"][k]
        assert got.keys() == want.keys()
        for key in want:
            assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), key
    lines = []
    again = run_targets([0, 2], ("bc",), p, tmp_path, names=["1", "3.1"], workers=0,
                        progress=lines.append)
    assert again["seeds"] == res["seeds"]
    starts = [s for s in lines if " done, " in s and "batch" in s]
    assert len(starts) == 4 and all("1 of 1 done, 0 batches" in s for s in starts), starts
