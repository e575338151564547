"""Parameter set: the paper's values, validation at load time, replace(), pytree behaviour.

References: Table 1 and Table 2 of Zhang et al. (Complexity 2020), typed here from the paper
text (shared/paper), not read back from the TOML file. Bad files are small TOML snippets merged
over the defaults by ``load_params(path)``; each must fail at load with a ParameterError whose
message names the field and says what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tandemarm
from tandemarm import ParameterError, Params, load_params
from tandemarm.params import default_params, from_dict, to_dict

# ------------------------------------------------------------------------------------------
# helpers


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    return json.dumps(v)  # numbers and (nested) arrays of numbers


def write_toml(tmp_path, tables: dict[str, dict[str, object]], name: str = "p.toml"):
    lines = []
    for group, tab in tables.items():
        lines.append(f"[{group}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in tab.items())
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def load_bad(tmp_path, tables) -> str:
    """Load a file that must be rejected; return the error message."""
    with pytest.raises(ParameterError) as exc:
        load_params(write_toml(tmp_path, tables))
    return str(exc.value)


# ------------------------------------------------------------------------------------------
# the paper's values


def test_defaults_load(params):
    assert isinstance(params, Params)
    assert isinstance(default_params(), Params)
    # load_params() returns the same values every time
    again = load_params()
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(again),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_rotor_radius_and_disc_area(params):
    # R = D/2 - σ = 0.33/2 - 0.001 = 0.164 m (Table 1, paper-audit finding 13)
    assert params.duct.radius == pytest.approx(0.164, abs=1e-15)
    assert params.duct.disc_area == pytest.approx(math.pi * 0.164**2, rel=1e-15)
    assert params.duct.disc_area == pytest.approx(0.0845, abs=1e-4)


def test_table1_values(params):
    assert params.vehicle.mass == 4.6
    np.testing.assert_array_equal(params.vehicle.inertia, np.diag([0.092, 0.283, 0.245]))
    np.testing.assert_array_equal(params.fuselage.drag_area, [0.034, 0.127, 0.133])
    assert params.rotor.n_blades == 4
    assert isinstance(params.rotor.n_blades, int)
    assert params.rotor.chord == 0.027
    assert params.rotor.theta0 == pytest.approx(math.radians(35.0), rel=1e-15)
    assert params.rotor.theta0 == pytest.approx(0.6108652381980153, rel=1e-15)
    assert params.rotor.theta_rw == pytest.approx(math.radians(18.0), rel=1e-15)
    assert params.duct.diameter == 0.33
    assert params.duct.tip_clearance == 0.001
    # p_cd = 0.32 m: front and rear duct centres on x_b
    np.testing.assert_array_equal(params.duct.x, [0.32, -0.32])
    assert params.arm.payload_max == 0.5  # m_grasp
    assert float(np.sum(params.arm.link_mass)) == pytest.approx(0.9, abs=1e-12)  # m_r


def test_table2_dh_values(params):
    np.testing.assert_array_equal(params.arm.a, [0.0, 0.15, 0.16])
    np.testing.assert_allclose(params.arm.alpha, np.radians([90.0, 0.0, 0.0]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(params.arm.d, [0.08, 0.0, 0.0])
    np.testing.assert_allclose(params.arm.q_min, np.radians([-90.0, 0.0, -150.0]), atol=1e-15)
    np.testing.assert_allclose(params.arm.q_max, np.radians([90.0, 150.0, 0.0]), atol=1e-15)
    # the range widths printed in Table 2: 180, 150, 150 deg
    np.testing.assert_allclose(np.degrees(params.arm.q_max - params.arm.q_min), [180, 150, 150],
                               atol=1e-12)


def test_angles_are_radians_inside(params):
    # every *_deg key of the file is converted; nothing in radians exceeds the deg-range
    assert params.vane.stall == pytest.approx(math.radians(10.0))
    assert params.mixer.delta_max == pytest.approx(math.radians(25.0))
    assert params.arm.base_yaw == pytest.approx(math.pi / 2)


def test_partial_file_is_merged_over_defaults(tmp_path, params):
    path = write_toml(tmp_path, {"duct": {"k_t": 0.4}, "rotor": {"theta0_deg": 30.0}})
    p = load_params(path)
    assert p.duct.k_t == 0.4
    assert p.rotor.theta0 == pytest.approx(math.radians(30.0))
    # everything else is the default
    assert p.duct.k_duct == params.duct.k_duct
    assert p.vehicle.mass == params.vehicle.mass
    np.testing.assert_array_equal(p.arm.link_inertia, params.arm.link_inertia)


def test_roundtrip_to_dict_from_dict(params):
    p2 = from_dict(to_dict(params))
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(p2),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15, atol=1e-300)
    assert p2.duct.momentum_model == params.duct.momentum_model
    assert p2.rotor.n_blades == params.rotor.n_blades


# ------------------------------------------------------------------------------------------
# validation at load time


@pytest.mark.parametrize("mass", [-1.0, 0.0])
def test_vehicle_mass_not_positive(tmp_path, mass):
    msg = load_bad(tmp_path, {"vehicle": {"mass": mass}})
    assert "vehicle.mass" in msg
    assert re.search(r"allowed \(0, 100\] kg", msg), msg


@pytest.mark.parametrize("value", [0.0, -0.1])
def test_link_mass_not_positive(tmp_path, value):
    msg = load_bad(tmp_path, {"arm": {"link_mass": [0.3, value, 0.25]}})
    assert "arm.link_mass[1]" in msg
    assert re.search(r"allowed \(0, 20\] kg", msg), msg


def test_inertia_not_positive_definite(tmp_path):
    msg = load_bad(tmp_path, {"vehicle": {"inertia": [[0.092, 0, 0], [0, -0.283, 0],
                                                      [0, 0, 0.245]]}})
    assert "vehicle.inertia" in msg and "positive definite" in msg


def test_inertia_positive_diagonal_but_indefinite(tmp_path):
    # diagonal > 0 yet eigenvalues 0.1 ± 0.2: indefinite
    msg = load_bad(tmp_path, {"vehicle": {"inertia": [[0.1, 0.2, 0], [0.2, 0.1, 0],
                                                      [0, 0, 0.15]]}})
    assert "vehicle.inertia" in msg and "positive definite" in msg


def test_inertia_not_symmetric(tmp_path):
    msg = load_bad(tmp_path, {"vehicle": {"inertia": [[0.092, 0.01, 0], [0, 0.283, 0],
                                                      [0, 0, 0.245]]}})
    assert "vehicle.inertia" in msg and "symmetric" in msg


def test_inertia_triangle_inequality_vehicle(tmp_path):
    msg = load_bad(tmp_path, {"vehicle": {"inertia": [[0.01, 0, 0], [0, 0.01, 0],
                                                      [0, 0, 0.5]]}})
    assert "vehicle.inertia" in msg and "triangle inequality" in msg


def test_inertia_triangle_inequality_link(tmp_path, params):
    li = np.array(params.arm.link_inertia)
    li[2] = np.diag([0.01, 0.01, 0.5])
    msg = load_bad(tmp_path, {"arm": {"link_inertia": li.tolist()}})
    assert "arm.link_inertia[2]" in msg and "triangle inequality" in msg


def test_inertia_triangle_equality_is_allowed(tmp_path):
    # a thin plate: I_zz = I_xx + I_yy exactly is a real rigid body
    p = load_params(write_toml(tmp_path, {"vehicle": {"inertia": [[0.1, 0, 0], [0, 0.2, 0],
                                                                  [0, 0, 0.3]]}}))
    assert p.vehicle.inertia[2, 2] == 0.3


def test_joint_limits_reversed(tmp_path):
    msg = load_bad(tmp_path, {"arm": {"q_min_deg": [90.0, 0.0, -150.0],
                                      "q_max_deg": [-90.0, 150.0, 0.0]}})
    assert "joint 1" in msg and "reversed" in msg
    assert "q_min = 90 deg" in msg and "q_max = -90 deg" in msg


def test_initial_posture_outside_limits(tmp_path):
    msg = load_bad(tmp_path, {"arm": {"q0_deg": [0.0, 160.0, 0.0]}})
    assert "arm.q0[1]" in msg and "[0, 150] deg" in msg


def test_unknown_key_typo(tmp_path):
    msg = load_bad(tmp_path, {"duct": {"k_tt": 0.5}})
    assert "duct.k_tt" in msg and "unknown" in msg
    assert "'k_t'" in msg  # the allowed keys are listed


def test_unknown_group(tmp_path):
    msg = load_bad(tmp_path, {"ducts": {"k_t": 0.5}})
    assert "ducts" in msg and "unknown parameter group" in msg and "'duct'" in msg


def test_wrong_unit_radians_for_degree_field(tmp_path):
    msg = load_bad(tmp_path, {"rotor": {"theta0": 0.6}})
    assert "rotor.theta0" in msg and "wrong unit" in msg and "rotor.theta0_deg" in msg


def test_wrong_unit_degrees_for_length_field(tmp_path):
    msg = load_bad(tmp_path, {"duct": {"x_deg": [0.32, -0.32]}})
    assert "duct.x_deg" in msg and "wrong unit" in msg and "'duct.x'" in msg and " m" in msg


def test_both_unit_twins_given(tmp_path):
    msg = load_bad(tmp_path, {"rotor": {"theta0_deg": 35.0, "theta0": 0.6}})
    assert "rotor.theta0" in msg


@pytest.mark.parametrize(("group", "key", "value", "pattern"), [
    ("duct", "k_t", 1.5, r"duct\.k_t' = 1\.5 .*allowed \[0, 1\]"),
    ("duct", "k_t", -0.1, r"duct\.k_t' = -0\.1 .*allowed \[0, 1\]"),
    ("duct", "k_duct", 3.5, r"duct\.k_duct' = 3\.5 .*allowed \[0, 3\]"),
    ("env", "rho", 0.0, r"env\.rho' = 0 kg/m\^3 .*allowed \[0\.1, 2\] kg/m\^3"),
    ("rotor", "theta0_deg", 100.0, r"rotor\.theta0' = 100 deg .*allowed \[-90, 90\] deg"),
    ("vane", "stall_deg", 0.0, r"vane\.stall' = 0 deg .*allowed \(0, 45\] deg"),
    ("rotor", "chord", 0.0, r"rotor\.chord' = 0 m .*allowed \(0, 0\.5\] m"),
])
def test_value_out_of_range(tmp_path, group, key, value, pattern):
    msg = load_bad(tmp_path, {group: {key: value}})
    assert re.search(pattern, msg), msg


def test_not_finite(tmp_path):
    msg = load_bad(tmp_path, {"duct": {"k_t": float("nan")}})
    assert "duct.k_t" in msg and "not finite" in msg


@pytest.mark.parametrize("value", ["half", [[1.0, 2.0], [3.0]]])
def test_non_numeric(tmp_path, value):
    msg = load_bad(tmp_path, {"duct": {"k_t": value}})
    assert "duct.k_t" in msg and "not numeric" in msg


@pytest.mark.parametrize("value", ["0.4", True])
def test_non_numeric_string_or_bool_rejected(tmp_path, value):
    msg = load_bad(tmp_path, {"duct": {"k_t": value}})
    assert "duct.k_t" in msg


def test_blade_count_bool_rejected(tmp_path):
    msg = load_bad(tmp_path, {"rotor": {"n_blades": True}})
    assert "rotor.n_blades" in msg


@pytest.mark.parametrize(("group", "key", "value", "shape"), [
    ("duct", "x", [0.32], "(1,)"),
    ("vehicle", "inertia", [0.092, 0.283, 0.245], "(3,)"),
    ("duct", "k_t", [0.5, 0.5], "(2,)"),
    ("fuselage", "drag_area", [[0.034, 0.127, 0.133]], "(1, 3)"),
])
def test_wrong_shape(tmp_path, group, key, value, shape):
    msg = load_bad(tmp_path, {group: {key: value}})
    assert f"{group}.{key}" in msg and f"shape {shape}" in msg and "expected" in msg


@pytest.mark.parametrize(("tables", "fragment"), [
    ({"rotor": {"n_blades": 0}}, "rotor.n_blades"),
    ({"rotor": {"n_blades": 4.5}}, "rotor.n_blades"),
    ({"vane": {"count": 9}}, "vane.count"),
    ({"duct": {"momentum_model": "exact"}}, "duct.momentum_model"),
    ({"duct": {"hub_moment_axes": "flapping"}}, "duct.hub_moment_axes"),
    ({"duct": {"diameter": 0.1, "tip_clearance": 0.06}}, "duct.tip_clearance"),
    ({"mixer": {"omega_min": 900.0}}, "mixer.omega_min"),
])
def test_cross_field_and_static_checks(tmp_path, tables, fragment):
    msg = load_bad(tmp_path, tables)
    assert fragment in msg


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[duct\nk_t = 0.5\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_params(bad)


def test_parameter_error_is_value_error():
    assert issubclass(ParameterError, ValueError)


# ------------------------------------------------------------------------------------------
# replace()


def test_replace_changes_one_field(params):
    p2 = params.replace(**{"duct.k_t": 0.4})
    assert p2.duct.k_t == 0.4
    assert params.duct.k_t == 0.5  # the original is unchanged (immutable)
    assert p2.duct.k_duct == params.duct.k_duct
    assert p2.vehicle.mass == params.vehicle.mass
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.duct.k_t = 0.3  # type: ignore[misc]


def test_replace_validates(params):
    with pytest.raises(ParameterError, match=r"duct\.k_t.*allowed \[0, 1\]"):
        params.replace(**{"duct.k_t": 1.5})
    with pytest.raises(ParameterError, match="triangle inequality"):
        params.replace(**{"vehicle.inertia": np.diag([0.01, 0.01, 0.5])})
    with pytest.raises(ParameterError, match=r"duct\.k_tt"):
        params.replace(**{"duct.k_tt": 0.5})
    with pytest.raises(ParameterError, match="unknown parameter"):
        params.replace(**{"ducts.k_t": 0.5})
    with pytest.raises(ParameterError, match="unknown parameter"):
        params.replace(**{"duct": 0.5})


def test_replace_degrees_and_static(params):
    p2 = params.replace(**{"rotor.theta0_deg": 30.0, "duct.hub_moment_axes": "paper"})
    assert p2.rotor.theta0 == pytest.approx(math.radians(30.0))
    assert p2.duct.hub_moment_axes == "paper"
    with pytest.raises(ParameterError, match="wrong unit"):
        params.replace(**{"rotor.theta0": 0.5})


def test_load_params_overrides(params):
    p2 = load_params(**{"duct.k_duct": 0.9})
    assert p2.duct.k_duct == 0.9
    with pytest.raises(ParameterError):
        load_params(**{"duct.k_duct": -1.0})


# ------------------------------------------------------------------------------------------
# pytree


STATIC = {"n_blades", "count", "hub_moment_axes", "momentum_model"}


def _leaf_names(p: Params) -> list[str]:
    flat, _ = jax.tree_util.tree_flatten_with_path(p)
    return [jax.tree_util.keystr(path) for path, _ in flat]


def test_params_is_pytree(params):
    leaves = jax.tree_util.tree_leaves(params)
    assert len(leaves) > 0
    names = _leaf_names(params)
    # numeric fields are leaves, the discrete choices are not
    assert any(n.endswith(".k_t") for n in names)
    assert any(n.endswith(".inertia") for n in names)
    for s in STATIC:
        assert not any(n.endswith("." + s) for n in names), s
    # the number of leaves is the number of non-static fields
    n_fields = sum(len(dataclasses.fields(getattr(params, g.name)))
                   for g in dataclasses.fields(params))
    assert len(leaves) == n_fields - len(STATIC)


def test_static_fields_are_in_the_treedef(params):
    t0 = jax.tree_util.tree_structure(params)
    t1 = jax.tree_util.tree_structure(params.replace(**{"duct.momentum_model": "paper"}))
    t2 = jax.tree_util.tree_structure(params.replace(**{"duct.k_t": 0.3}))
    assert t0 != t1  # static metadata → a different tree (jit retraces)
    assert t0 == t2  # numeric change → same tree, new leaves


def test_jit_of_function_taking_params(params):
    @jax.jit
    def f(p: Params):
        # static fields stay Python values inside the trace
        assert isinstance(p.rotor.n_blades, int)
        branch = 1.0 if p.duct.momentum_model == "consistent" else -1.0
        return p.vehicle.mass * p.rotor.n_blades * branch + p.duct.radius

    assert float(f(params)) == pytest.approx(4.6 * 4 + 0.164, rel=1e-15)
    p2 = params.replace(**{"duct.momentum_model": "paper", "vehicle.mass": 5.0})
    assert float(f(p2)) == pytest.approx(-5.0 * 4 + 0.164, rel=1e-15)


def test_grad_and_tree_map_over_params(params):
    from tandemarm.model.ducted_fan import ducted_fan

    def thrust(p):
        return ducted_fan(p, 450.0, 450.0, jnp.array([2.0, 0.0, 0.0])).T

    g = jax.jit(jax.grad(thrust))(params)
    assert isinstance(g, Params)
    for leaf in jax.tree_util.tree_leaves(g):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # the rotor's thrust grows with blade chord (more blade area at fixed inflow balance)
    assert float(g.rotor.chord) > 0
    # the structure survives tree_map (leaves scaled, statics kept)
    p2 = jax.tree_util.tree_map(lambda x: x * 1.0, params)
    assert isinstance(p2, Params) and p2.rotor.n_blades == 4
    assert tandemarm.Params is Params
