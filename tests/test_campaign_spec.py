"""Campaign specifications (issue 17): checks that name the field, and draws that are a
function of (specification, run index) alone."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from tandemarm.campaign import SpecError, load_campaign, parse_campaign
from tandemarm.params import load_params

SPEC = {
    "campaign": {"mission": "2", "controllers": ["bc", "wbc"], "runs": 50, "seed": 7},
    "uncertain": {
        "vehicle.mass": {"dist": "uniform", "relative": True, "low": -0.1, "high": 0.1},
        "vehicle.inertia": {"dist": "normal", "relative": True, "sigma": 0.05, "low": -0.1,
                            "high": 0.1},
        "duct.k_duct": {"dist": "uniform", "low": -0.05, "high": 0.05},
        "payload": {"dist": "choice", "values": [0.0, 0.1, 0.5]},
        "gust": {"dist": "choice", "values": ["light", "moderate"]},
    },
}


def _spec(**changes):
    """SPEC with changes at "|"-joined paths ("campaign|runs": 3, "uncertain|payload|values");
    None deletes the key."""
    s = copy.deepcopy(SPEC)
    for key, value in changes.items():
        *path, last = key.split("|")
        d = s
        for k in path:
            d = d.setdefault(k, {})
        if value is None:
            d.pop(last)
        else:
            d[last] = value
    return s


@pytest.fixture(scope="module")
def campaign():
    return parse_campaign(SPEC)


@pytest.mark.parametrize(("changes", "message"), [
    ({"extra": {}}, r"unknown table\(s\) \['extra'\]"),
    ({"campaign|runz": 3}, r"campaign: unknown key\(s\) \['runz'\]"),
    ({"campaign|mission": "5"}, r"campaign.mission = '5': allowed"),
    ({"campaign|controllers": ["bc", "pid"]}, r"campaign.controllers .*'wbc'"),
    ({"campaign|controllers": ["bc", "bc"]}, "each controller once"),
    ({"campaign|runs": 0}, r"campaign.runs = 0: an integer in \[1, 1000000\]"),
    ({"campaign|runs": 2.5}, "campaign.runs = 2.5"),
    ({"campaign|seed": -1}, "campaign.seed = -1"),
    ({"campaign|config": "no_such_file.toml"}, "campaign.config: parameter file not found"),
    ({"uncertain|vehicle.mas": {"dist": "uniform", "low": 0, "high": 1}},
     r"uncertain.'vehicle.mas': not a parameter"),
    ({"uncertain|duct.momentum_model": {"dist": "choice", "values": ["consistent"]}},
     "static setting"),
    ({"uncertain|vehicle.mass|dist": "lognormal"}, "dist = 'lognormal': allowed uniform"),
    ({"uncertain|vehicle.mass|sigma": 0.1}, r"unknown key\(s\) \['sigma'\] for dist"),
    ({"uncertain|vehicle.mass|high": None}, r"needs \['high'\]"),
    ({"uncertain|vehicle.mass|high": -0.2}, "must be below high"),
    ({"uncertain|vehicle.mass|low": float("nan")}, "must be a finite number"),
    ({"uncertain|vehicle.mass|low": -1.5},
     r"the value at -1.5 \(relative\) makes an invalid vehicle: 'vehicle.mass' = -2.3 kg"),
    ({"uncertain|vehicle.inertia|sigma": 0.0}, "sigma = 0: must be > 0"),
    ({"uncertain|vehicle.inertia|low": 0.01}, "must hold 0"),
    ({"uncertain|vehicle.inertia|sigma": 1e3}, r"holds 8e-05 of the normal's mass"),
    ({"uncertain|vehicle.inertia|relative": False}, "array parameter .* relative = true"),
    ({"uncertain|vehicle.mass|relative": "yes"}, "relative = 'yes': must be true or false"),
    ({"uncertain|payload|values": [0.0, 2.0]}, r"2 kg is out of range: allowed \[0, 0.5\] kg"),
    ({"uncertain|payload|values": []}, "non-empty list"),
    ({"uncertain|gust|values": ["light", "hurricane"]}, r"\['hurricane'\] not allowed"),
    ({"campaign": None}, "the .campaign. table is missing"),
])
def test_a_bad_spec_is_refused_naming_the_field(changes, message):
    with pytest.raises(SpecError, match=message):
        parse_campaign(_spec(**changes))


def test_draws_are_a_function_of_the_spec_and_the_index(campaign):
    a = [campaign.draw(i) for i in range(campaign.runs)]
    assert a == [campaign.draw(i) for i in range(campaign.runs)]  # repeatable
    # changing the run count, or adding a quantity, changes no other draw
    more = parse_campaign(_spec(**{"campaign|runs": 200,
                                   "uncertain|duct.k_t": {"dist": "uniform", "relative": True,
                                                          "low": -0.2, "high": 0.2}}))
    for i in range(campaign.runs):
        b = more.draw(i)
        assert {k: b.values[k] for k in a[i].values} == a[i].values
        assert (b.noise_seed, b.gust_seed, b.joint_seed) == (a[i].noise_seed, a[i].gust_seed,
                                                             a[i].joint_seed)
    # another master seed draws otherwise; every run its own seeds
    other = parse_campaign(_spec(**{"campaign|seed": 8}))
    assert other.draw(0).values != a[0].values
    assert len({d.noise_seed for d in a}) == len(a)
    with pytest.raises(IndexError, match="allowed 0 … 49"):
        campaign.draw(50)


def test_distributions_stay_in_their_bounds_and_have_their_moments():
    c = parse_campaign(_spec(**{"campaign|runs": 4000}))
    d = [c.draw(i).values for i in range(c.runs)]
    m = np.array([v["vehicle.mass"] for v in d])
    j = np.array([v["vehicle.inertia"] for v in d])
    assert m.min() >= -0.1 and m.max() <= 0.1 and j.min() >= -0.1 and j.max() <= 0.1
    n = len(m)
    # uniform on [-0.1, 0.1]: mean 0, variance 0.2²/12 (4-sigma tolerances on the estimates)
    assert abs(m.mean()) < 4 * 0.2 / math.sqrt(12 * n)
    assert abs(m.var() - 0.2**2 / 12) < 4 * 0.2**2 / 12 * math.sqrt(0.8 / n)
    # normal σ = 0.05 truncated at ±2σ: variance σ² (1 − 2 a φ(a) / (2Φ(a) − 1)), a = 2
    a = 2.0
    phi = math.exp(-a * a / 2) / math.sqrt(2 * math.pi)
    big_phi = 0.5 * (1 + math.erf(a / math.sqrt(2)))
    var = 0.05**2 * (1 - 2 * a * phi / (2 * big_phi - 1))
    assert abs(j.mean()) < 4 * math.sqrt(var / n)
    assert abs(j.var() / var - 1) < 4 * math.sqrt(2 / n)
    # a choice draws each of its values, equally often
    counts = {v: sum(x["payload"] == v for x in d) for v in (0.0, 0.1, 0.5)}
    for k in counts.values():
        assert abs(k - n / 3) < 4 * math.sqrt(n * (1 / 3) * (2 / 3))
    assert {x["gust"] for x in d} == {"light", "moderate"}


def test_the_run_vehicle_has_the_drawn_values(campaign):
    nominal = load_params()
    run = campaign.draw(3)
    p = campaign.params_for(run)
    x = run.values
    assert float(p.vehicle.mass) == pytest.approx(float(nominal.vehicle.mass)
                                                  * (1 + x["vehicle.mass"]), rel=1e-14)
    np.testing.assert_allclose(np.asarray(p.vehicle.inertia),
                               np.asarray(nominal.vehicle.inertia) * (1 + x["vehicle.inertia"]),
                               rtol=1e-14)
    assert float(p.duct.k_duct) == pytest.approx(float(nominal.duct.k_duct)
                                                 + x["duct.k_duct"], rel=1e-14)
    # nothing else moved
    assert float(p.duct.k_t) == float(nominal.duct.k_t)
    assert float(p.vane.stall) == float(nominal.vane.stall)


def test_an_angle_is_drawn_in_degrees():
    c = parse_campaign(_spec(**{"uncertain": {"vane.stall": {
        "dist": "uniform", "low": -2.0, "high": 2.0}}}))
    nominal = load_params()
    run = c.draw(0)
    got = math.degrees(float(c.params_for(run).vane.stall))
    assert got == pytest.approx(math.degrees(float(nominal.vane.stall))
                                + run.values["vane.stall"], rel=1e-12)


def test_spec_file_and_digest(tmp_path, campaign):
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\nmission = "2"\ncontrollers = ["bc", "wbc"]\nruns = 50\nseed = 7\n'
                 '[uncertain."vehicle.mass"]\ndist = "uniform"\nrelative = true\nlow = -0.1\n'
                 'high = 0.1\n')
    c = load_campaign(f)
    assert c.draw(4).values["vehicle.mass"] == campaign.draw(4).values["vehicle.mass"]
    assert c.digest == load_campaign(f).digest != campaign.digest
    with pytest.raises(SpecError, match="not valid TOML"):
        f.write_text("[campaign\n")
        load_campaign(f)
    with pytest.raises(SpecError, match="campaign file not found"):
        load_campaign(tmp_path / "none.toml")


def test_digest_follows_the_vehicle_file(tmp_path):
    """The same specification over an edited parameter file is another campaign (its
    directory must not mix the two vehicles' runs)."""
    veh = tmp_path / "veh.toml"
    veh.write_text("[vehicle]\nmass = 4.6\n")
    spec = tmp_path / "c.toml"
    spec.write_text('[campaign]\nmission = "2"\ncontrollers = ["bc"]\nruns = 3\n'
                    'config = "veh.toml"\n')
    a = load_campaign(spec).digest
    assert load_campaign(spec).digest == a
    veh.write_text("[vehicle]\nmass = 4.7\n")
    assert load_campaign(spec).digest != a


def _grid(**camp):
    box = {"dist": "choice", "relative": True}
    return {"campaign": {"mission": "2", "controllers": ["wbc"], "design": "grid", **camp},
            "uncertain": {"vehicle.mass": {**box, "values": [-0.1, 0.1]},
                          "duct.k_t": {**box, "values": [-0.2, 0.0, 0.2]}}}


def test_grid_flies_every_combination_once():
    """design = "grid": the full factorial (itertools.product over the sorted names)."""
    import itertools

    c = parse_campaign(_grid(seeds="fixed", first_seed=4))
    assert c.runs == 6
    got = [(d.values["duct.k_t"], d.values["vehicle.mass"]) for d in map(c.draw, range(6))]
    assert got == list(itertools.product([-0.2, 0.0, 0.2], [-0.1, 0.1]))
    assert {c.draw(i).noise_seed for i in range(6)} == {4}  # one seed for every corner
    ix = parse_campaign(_grid(seeds="index", first_seed=10))
    assert [ix.draw(i).joint_seed for i in range(6)] == list(range(10, 16))


@pytest.mark.parametrize(("change", "match"), [
    ({"runs": 5}, "a grid of these choices has 6 combinations"),
    ({"first_seed": 2}, "first_seed goes with seeds"),
    ({"first_seed": -1, "seeds": "index"}, "first_seed = -1"),
    ({"design": "lhs"}, r"campaign.design = 'lhs': allowed \['random', 'grid'\]"),
])
def test_grid_and_seed_options_refused(change, match):
    with pytest.raises(SpecError, match=match):
        parse_campaign(_grid(**change))


def test_grid_needs_choices():
    raw = _grid()
    raw["uncertain"]["vehicle.mass"] = {"dist": "uniform", "relative": True, "low": -0.1,
                                        "high": 0.1}
    with pytest.raises(SpecError, match=r"must be dist = \"choice\" \(not: \['vehicle.mass'\]"):
        parse_campaign(raw)


def test_a_run_is_prepared_once_for_every_controller(campaign, monkeypatch):
    """The runner flies batch k of every controller before batch k + 1, and a process keeps
    the prepared runs (vehicle, trim, mission signals): the second controller's batch
    prepares nothing again; another design trim or campaign is prepared anew; the table
    stays within its bound."""
    from types import SimpleNamespace

    from tandemarm.campaign import batch as bt
    from tandemarm.campaign.runner import _batches

    order = _batches(campaign, set(), 20)
    assert [(c, ch[0]) for c, ch in order] == [("bc", 0), ("wbc", 0), ("bc", 20), ("wbc", 20),
                                              ("bc", 40), ("wbc", 40)]
    calls = []
    real = bt._prepare
    monkeypatch.setattr(bt, "_prepare", lambda *a: calls.append(a[2].index) or real(*a))
    monkeypatch.setattr(bt, "_LANES", bt.OrderedDict())
    from tandemarm.trim import hover_trim

    design = SimpleNamespace(x_trim=np.asarray(hover_trim(campaign.nominal).x))
    digest = campaign.digest
    first = [bt._prepared(campaign, digest, design, i, 0.01, 3) for i in range(3)]
    again = [bt._prepared(campaign, digest, design, i, 0.01, 3) for i in range(3)]
    assert calls == [0, 1, 2] and all(a is b for a, b in zip(first, again, strict=True))
    assert not first[0].error and first[0].exo[0]["q_ref"].shape[1] == 9
    other = SimpleNamespace(x_trim=design.x_trim + 1e-3)
    bt._prepared(campaign, digest, other, 0, 0.01, 3)
    assert calls == [0, 1, 2, 0] and len(bt._LANES) == 3  # the oldest went
    bt._prepared(campaign, digest, design, 0, 0.01, 3)
    assert calls == [0, 1, 2, 0, 0]
    bt._prepared(campaign, "another campaign's digest", design, 0, 0.01, 3)
    assert calls == [0, 1, 2, 0, 0, 0]


def test_a_batch_flies_with_blas_on_one_thread(monkeypatch):
    """While a batch flies, BLAS runs on one thread (a lane's small matrix products would
    otherwise wake OpenBLAS's other threads on the cores the other lanes fly on), and the
    process's setting is restored after, also when the batch raises."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from tandemarm.campaign import batch
    from tandemarm.control.composite import placeholder_design

    def blas_threads() -> dict[str, int]:  # each BLAS library loaded: its threads
        return {i["filepath"]: i["num_threads"] for i in threadpool_info()
                if i["user_api"] == "blas"}

    seen = []

    def lanes(campaign, controller, design, indices, *args):
        seen.append(blas_threads())
        return [({"index": i}, None, 0.0) for i in indices]

    monkeypatch.setattr(batch, "_fly_in_lanes", lanes)
    monkeypatch.setattr(batch, "_fly_vmapped", lambda c, k, d, indices, *a: lanes(c, k, d,
                                                                                    indices))
    camp = parse_campaign({"campaign": {"mission": "1", "controllers": ["bc"], "runs": 4}})
    with threadpool_limits(limits=2, user_api="blas"):  # a process with two BLAS threads
        before = blas_threads()
        out = batch.fly_batch(camp, "bc", placeholder_design(), [0, 1, 2], 4)
        assert [r["index"] for r in out.rows] == [0, 1, 2]
        assert {k: v for k, v in blas_threads().items() if k in before} == before

        def boom(*a):
            raise RuntimeError("lane failed")

        monkeypatch.setattr(batch, "_fly_in_lanes", boom)
        monkeypatch.setattr(batch, "_fly_vmapped", boom)
        with pytest.raises(RuntimeError, match="lane failed"):
            batch.fly_batch(camp, "bc", placeholder_design(), [0], 4)
        assert {k: v for k, v in blas_threads().items() if k in before} == before
    assert before and all(v == 2 for v in before.values())
    assert seen and all(n == 1 for s in seen for n in s.values())


def test_batches_at_once_keep_one_blas_thread_until_the_last_ends():
    """Two batches of one process overlapping (a scheduler's worker with two threads): the
    first to end leaves BLAS on one thread for the other; the last restores the setting."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from tandemarm.campaign.batch import _one_blas_thread

    def blas_threads() -> set[int]:
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    with threadpool_limits(limits=2, user_api="blas"):
        first, second = _one_blas_thread(), _one_blas_thread()
        first.__enter__()
        second.__enter__()
        assert blas_threads() == {1}
        first.__exit__(None, None, None)  # the first batch ends; the second still flies
        assert blas_threads() == {1}
        second.__exit__(None, None, None)
        assert blas_threads() == {2}
