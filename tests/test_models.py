"""Kinematic models: FK, book tables, counts and ranks, conversions, singularity warnings (book chapter 3)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calib import se3
from calib.errors import ConversionError, ModelError, SingularityWarning
from calib.models import (
    CONVENTIONS,
    CPCModel,
    DHModel,
    HayatiModel,
    Joint,
    MCPCModel,
    URDFModel,
    convert,
    cpc_from_matrix,
    cpc_from_model,
    cpc_rotation,
    cpc_shape,
    dh_family_from_model,
    greedy_independent,
    hayati_from_model,
    max_fk_difference,
    mcpc_from_matrix,
    model_from_dict,
    model_to_dict,
    numerical_rank,
    pose_jacobian_fd,
    robots,
    urdf_model_from_model,
)
from tests.helpers import assert_close, assert_poses_close, random_dh_model, random_qs

# Exact conversions only reorder products of 4x4 matrices: 1e-10 m / rad leaves room for rounding on
# robots a few metres across while catching any formula error (which shows at 1e-4 or worse).
FK_TOL = 1e-10


def test_puma_cpc_golden_value_at_zero() -> None:
    # Notes ch05-06 E2.2: nominal Table 6.6.1 at q = 0 gives p = (1411.51, 1149.09, 967.90) mm and R = I.
    T = robots.puma560_cpc_nominal().fk(None, np.zeros(6))
    assert_close(T[:3, 3], [1.41151, 1.14909, 0.96790], atol=1e-12)
    assert_close(T[:3, :3], np.eye(3), atol=1e-12)


def test_fk_broadcasts_over_batch_axes() -> None:
    model = robots.puma560_cpc_nominal()
    qs = random_qs(model, 12, np.random.default_rng(0)).reshape(3, 4, 6)
    T = model.fk(None, qs)
    assert T.shape == (3, 4, 4, 4)
    assert_close(T[2, 1], model.fk(None, qs[2, 1]))
    frames = model.link_frames(None, qs)
    assert frames.shape == (3, 4, 7, 4, 4)
    assert_close(frames[..., -1, :, :], T)


def test_cpc_rotation_properties() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        b = rng.normal(size=3)
        b[2] = abs(b[2]) - 0.5  # also b_z < 0, which identification may reach (book line 1900)
        b /= np.linalg.norm(b)
        R = cpc_rotation(b)
        assert_close(R.T @ R, np.eye(3), atol=1e-14)
        assert_close(np.linalg.det(R), 1.0, atol=1e-14)
        assert_close(R[:, 2], b, atol=1e-15)
        # Rot(k, arccos b_z) with k = e_z x b / |e_z x b| (eq. 3.4.3, corrected).
        k = np.array([-b[1], b[0], 0.0]) / np.hypot(b[0], b[1])
        assert_close(R, se3.axis_angle_rotation(k, np.arccos(b[2]))[:3, :3], atol=1e-13)
    assert_close(cpc_rotation([0.0, 0.0, 1.0]), np.eye(3), atol=0.0)


def test_cpc_extraction_round_trip_notes_case() -> None:
    # Notes A2 (2): B = Rz(0.4) R(b) Rz(0.25) Tr(1, 2, 3) extracts back exactly (eq. 3.5.3 corrected).
    b = np.array([0.2, -0.3, 0.932738])
    B = se3.rot_z(0.4) @ cpc_shape(b, 0.25, [1.0, 2.0, 3.0])
    b_out, beta, l = cpc_from_matrix(B, q=0.4, kind="revolute")
    assert_close(b_out, b / np.linalg.norm(b), atol=1e-14)
    assert_close(beta, 0.25, atol=1e-14)
    assert_close(l, [1.0, 2.0, 3.0], atol=1e-13)
    Bp = se3.trans_z(0.7) @ cpc_shape(b, -1.0, [0.1, 0.2, 0.3])
    b_out, beta, l = cpc_from_matrix(Bp, q=0.7, kind="prismatic")
    assert_close([*b_out, beta, *l], [*(b / np.linalg.norm(b)), -1.0, 0.1, 0.2, 0.3], atol=1e-13)


def test_cpc_extraction_refuses_antiparallel_axis() -> None:
    B = se3.rot_x(np.pi)
    with pytest.raises(ConversionError, match="flip the sense"):
        cpc_from_matrix(B, kind=None)


def test_puma_dh_table_converts_to_the_book_cpc_rows() -> None:
    # Notes 3.10.1: D-H rows of Table 10.4.1 map through B_i = A_i(0) to these CPC values.
    dh = robots.puma560_dh()
    S = dh.shapes(dh.nominal)
    expected = [((-1, 0, 0), np.pi / 2, (0, 0, 0)), ((0, 0, 1), 0.0, (0.4318, 0, 0.14909)),
                ((1, 0, 0), np.pi / 2, (-0.02032, 0, 0)), ((0, 1, 0), 0.0, (0, -0.43307, 0)),
                ((0, -1, 0), 0.0, (0, 0, 0))]
    for i, (b, beta, l) in enumerate(expected, start=1):
        b_out, beta_out, l_out = cpc_from_matrix(S[i], kind=None)
        assert_close(b_out, b, atol=1e-12, what=f"b_{i}")
        assert_close(l_out, l, atol=1e-12, what=f"l_{i}")
        if i in (1, 3):
            assert_close(beta_out, beta, atol=1e-12)


def test_puma_tables_describe_the_same_arm() -> None:
    # The book's PUMA tables in three conventions agree on the arm's invariants (link lengths and offsets
    # between axes) to the tables' own rounding (431.82 vs 431.8 mm, 433.05 vs 433.07 mm).
    invariants = []
    for model in (robots.puma560_cpc_nominal(), robots.puma560_dh(), robots.puma560_mcpc()):
        # Drop each table's world placement (BASE): it is not a property of the arm.
        chain = urdf_model_from_model(model)
        dh = dh_family_from_model(chain.with_nominal(np.concatenate([np.zeros(6), chain.nominal[6:]])))
        links = dh.nominal[10:26].reshape(4, 4)  # theta, d, a, alpha of links 2..5 (link 1's d is the
        invariants.append(np.sort(np.abs(np.concatenate([links[:, 1], links[:, 2]]))))  # BASE's choice)
    for other in invariants[1:]:
        assert_close(other, invariants[0], atol=2.1e-4)


@pytest.mark.parametrize("structure", ["RR", "RRR", "RRP", "RRPR", "RRRRRR", "RPRRRR", "RRRRRP"])
@pytest.mark.parametrize("convention", ["dh", "cpc", "mcpc"])
def test_independent_set_has_full_rank_and_the_complete_count(structure: str, convention: str) -> None:
    # Book eq. 3.3.6 and notes 3.14: the rule-based independent set has 4R + 2P + 6 parameters and the
    # pose Jacobian restricted to it has full rank, while adding any redundant parameter does not raise it.
    rng = np.random.default_rng(len(structure) * 7 + CONVENTIONS.index(convention))
    model = convert(random_dh_model(structure, rng), convention)
    qs = random_qs(model, 60, rng)
    J = pose_jacobian_fd(model, model.nominal, qs)
    mask = model.independent_mask()
    n_rev = structure.count("R")
    assert model.complete_count() == 4 * n_rev + 2 * (len(structure) - n_rev) + 6
    assert mask.sum() == model.complete_count()
    assert numerical_rank(J[:, mask]) == model.complete_count()
    assert numerical_rank(J) == model.complete_count()
    # CPC's unit-vector components (one per shape) follow from the others: held in every subset.
    dependent = model.dependent_parameters()
    assert len(dependent) == (len(structure) + 1 if convention == "cpc" else 0)
    assert dependent <= set(model.redundant()) and not any(mask[model.param_names.index(n)] for n in dependent)


def test_numerical_selection_handles_a_gantry() -> None:
    # PPPRRR: the book's count 24 (notes 3.14). No simple rule covers three prismatic joints in a row,
    # so the numerical greedy selection must find 24 independent columns.
    rng = np.random.default_rng(5)
    model = convert(random_dh_model("PPPRRR", rng), "cpc")
    J = pose_jacobian_fd(model, model.nominal, random_qs(model, 60, rng))
    keep = greedy_independent(J, np.arange(model.n_params))
    assert keep.sum() == numerical_rank(J) == 24


def test_urdf_model_independent_set_is_found_numerically() -> None:
    model = urdf_model_from_model(robots.puma560_cpc_nominal())
    mask = model.independent_mask()
    assert mask.sum() == 30
    names = [n for n, k in zip(model.param_names, mask, strict=True) if k]
    assert "q2.offset" in names and "q1.offset" not in names  # joint 1's offset is the BASE's yaw


def test_dh_rank_deficiency_names_the_parallel_pair() -> None:
    # Notes ch05-06 E2.8: in D-H the PUMA's parallel joints 2 and 3 leave d_2 and d_3 dependent.
    model = robots.puma560_dh()
    qs = random_qs(model, 40, np.random.default_rng(3))
    J = pose_jacobian_fd(model, model.nominal, qs)[:, model.independent_mask()]
    assert numerical_rank(J) == 29
    _, _, vt = np.linalg.svd(J / np.linalg.norm(J, axis=0))
    null = vt[-1]
    names = [n for n, k in zip(model.param_names, model.independent_mask(), strict=True) if k]
    top = {names[i] for i in np.argsort(-np.abs(null))[:2]}
    assert top == {"link2.d", "link3.d"}
    hayati = hayati_from_model(model)
    assert hayati.forms[1] == "hayati"
    Jh = pose_jacobian_fd(hayati, hayati.nominal, qs)[:, hayati.independent_mask()]
    assert numerical_rank(Jh) == 30 == hayati.independent_mask().sum()


def _library_models() -> list[tuple[str, object]]:
    return [(key, entry.nominal()) for key, entry in robots.ROBOTS.items()]


@pytest.mark.parametrize(("key", "model"), _library_models())
def test_conversions_of_library_robots_are_exact(key: str, model: DHModel) -> None:
    qs = random_qs(model, 30, np.random.default_rng(11))
    for convention in CONVENTIONS:
        try:
            other = convert(model, convention)
        except ConversionError as exc:
            # The only refusals are the book's singularities, each explained (sections 3.3.2, 3.5, 3.12).
            assert any(w in str(exc) for w in ("horizontal", "flip the sense", "MCPC singularity")), str(exc)
            continue
        dp, dr = max_fk_difference(model, other, qs)
        assert dp < FK_TOL and dr < FK_TOL, (key, convention, dp, dr)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), structure=st.sampled_from(["RRRRRR", "RRPR", "RPRRRR", "RRP"]))
def test_conversion_round_trips_on_random_robots(seed: int, structure: str) -> None:
    rng = np.random.default_rng(seed)
    dh = random_dh_model(structure, rng)
    qs = random_qs(dh, 20, rng)
    cpc = cpc_from_model(dh)
    assert_poses_close(cpc.fk(None, qs), dh.fk(None, qs), position_m=FK_TOL, rotation_rad=FK_TOL)
    # Canonical CPC: beta_i and l_iz of links 0..n-1 are zero (notes 3.9).
    rows = cpc.nominal.reshape(-1, 7)
    assert_close(rows[:-1, 3], 0.0, atol=1e-12)
    assert_close(rows[:-1, 6], 0.0, atol=1e-12)
    back = dh_family_from_model(cpc)
    assert_poses_close(back.fk(None, qs), dh.fk(None, qs), position_m=FK_TOL, rotation_rad=FK_TOL)
    # The book's D-H frames are unique for non-parallel axes: CPC -> D-H recovers the D-H table itself,
    # but for link 1's theta and d, which the canonical CPC BASE moves downstream (both redundant).
    assert_close(back.nominal[8:-6], dh.nominal[8:-6], atol=1e-9)
    for convention in ("mcpc", "hayati", "urdf"):
        other = convert(dh, convention)
        assert_poses_close(other.fk(None, qs), dh.fk(None, qs), position_m=FK_TOL, rotation_rad=FK_TOL)
        again = cpc_from_model(other)
        assert_close(again.nominal, cpc.nominal, atol=1e-9)


def test_urdf_axes_other_than_z_convert_exactly() -> None:
    rng = np.random.default_rng(4)
    base = urdf_model_from_model(random_dh_model("RRRRRR", rng))
    axes = rng.normal(size=(6, 3))
    axes[:, 2] = np.abs(axes[:, 2]) * np.sign(rng.uniform(-1, 1, 6))  # some axes point down
    model = URDFModel(joints=base.joints, nominal=base.nominal + rng.normal(scale=0.1, size=base.n_params),
                      axes=axes)
    qs = random_qs(model, 20, rng)
    for convention in ("cpc", "dh", "hayati", "urdf"):
        other = convert(model, convention)
        assert_poses_close(other.fk(None, qs), model.fk(None, qs), position_m=FK_TOL, rotation_rad=FK_TOL)


def test_dh_jumps_where_cpc_stays_continuous_example_3_4_3() -> None:
    # Notes 3.8: L = 500 mm, axis i+1 tilted by e_y = 0.001 about x through (0, L, 0).
    # D-H: a goes 500 -> 0 and |d| 0 -> about 5e5 mm; CPC l moves by less than a micrometre.
    L, e = 0.5, 0.001
    joints = tuple(Joint(f"q{i}") for i in (1, 2, 3))
    straight = cpc_from_model(DHModel(joints=joints, nominal=np.array(
        [0.0] * 6 + [-np.pi / 2, 0, L, 0] + [0, 0, 0, 0.3] + [0.0, 0.1, 0, 0, 0, 0])))
    tilted = straight.nominal.copy()
    tilted[7:10] = [0.0, e, np.sqrt(1 - e * e)]  # link 1 b
    tilted_model = straight.with_nominal(tilted)
    assert np.abs(tilted_model.nominal[11:14] - straight.nominal[11:14]).max() < 1e-6
    dh_straight = dh_family_from_model(straight)
    dh_tilted = dh_family_from_model(tilted_model)
    a_straight, d_next_tilted = dh_straight.nominal[8], dh_tilted.nominal[7]
    assert abs(a_straight) == pytest.approx(L, abs=1e-12)
    assert abs(dh_tilted.nominal[8]) < 1e-6
    assert abs(d_next_tilted) == pytest.approx(L / e, rel=1e-3)


def test_mcpc_alpha_jumps_near_x_parallel_axes_section_3_12() -> None:
    # Notes 3.12 table: the next axis near -x; alpha depends only on the direction of a tiny tilt.
    for (e1, e2), alpha_deg in (((0.001, 0), -90.0), ((0, 0.001), 0.0), ((0.0007, 0.0007), -45.0),
                                ((-0.001, 0), 90.0)):
        b = np.array([-np.sqrt(1 - e1 * e1 - e2 * e2), e1, e2])
        z = b
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        V = se3.make_transform(np.column_stack([x, np.cross(z, x), z]), np.zeros(3))
        alpha, beta, *_ = mcpc_from_matrix(V)
        assert np.rad2deg(alpha) == pytest.approx(alpha_deg, abs=1e-3)
        assert np.rad2deg(beta) == pytest.approx(-89.943, abs=2e-3)


def _warn_kinds(model: object, params: np.ndarray | None = None) -> set[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = model.warn_singularities(params)  # type: ignore[attr-defined]
    assert len(caught) == len(found) and all(issubclass(w.category, SingularityWarning) for w in caught)
    return {f"{s.kind}:{s.block}" for s in found}


def test_singularity_warnings() -> None:
    assert _warn_kinds(robots.puma560_dh()) == {"dh_parallel:link2"}
    assert _warn_kinds(robots.puma560_cpc_nominal()) == set()
    cpc = robots.puma560_cpc_nominal()
    p = cpc.nominal.copy()
    p[14:17] = [0.0, 1e-3, -np.sqrt(1 - 1e-6)]  # link 2's b almost -e_z
    assert _warn_kinds(cpc, p) == {"cpc_antiparallel:link2"}
    mcpc = robots.puma560_mcpc()
    p = mcpc.nominal.copy()
    p[6 * 2 + 1] = np.pi / 2 - 1e-5  # link 2's beta: the next axis along x
    p[-5] = np.pi / 2  # tool beta: gimbal lock
    assert _warn_kinds(mcpc, p) == {"mcpc_x_parallel:link2", "euler_gimbal:tool"}
    dh = robots.puma560_dh()
    p = dh.nominal.copy()
    p[2] = np.pi / 2  # BASE alpha
    assert "euler_gimbal:base" in _warn_kinds(dh, p)
    forced = HayatiModel(joints=dh.joints, nominal=hayati_from_model(dh).nominal,
                         forms=hayati_from_model(dh).forms)
    p = forced.nominal.copy()
    p[forced.index("link2.alpha")] = np.pi / 2
    assert "hayati_not_parallel:link2" in _warn_kinds(forced, p)
    urdf = urdf_model_from_model(robots.puma560_cpc_nominal())
    p = urdf.nominal.copy()
    p[urdf.index("q3.pitch")] = np.pi / 2
    assert _warn_kinds(urdf, p) == {"euler_gimbal:q3"}


@pytest.mark.parametrize(("key", "model"), _library_models())
def test_model_json_round_trip(key: str, model: DHModel) -> None:
    for convention in ("cpc", "urdf", "hayati", key and model.convention):
        try:
            m = convert(model, convention)
        except ConversionError:
            continue
        again = model_from_dict(model_to_dict(m))
        assert type(again) is type(m) and again.joints == m.joints
        assert_close(again.nominal, m.nominal, atol=0.0)


def test_model_json_errors_name_the_problem() -> None:
    data = model_to_dict(robots.planar_2r())
    with pytest.raises(ModelError, match="format"):
        model_from_dict({**data, "format": "x"})
    with pytest.raises(ModelError, match="convention must be one of"):
        model_from_dict({**data, "convention": "zz"})
    bad = dict(data)
    bad["parameters"] = {k: v for k, v in data["parameters"].items() if k != "link1.a"}
    with pytest.raises(ModelError, match="link1.a"):
        model_from_dict(bad)


def test_bad_model_input_is_refused() -> None:
    with pytest.raises(ModelError, match="expected 16 nominal parameters"):
        DHModel(joints=(Joint("q1"), Joint("q2")), nominal=np.zeros(5))
    with pytest.raises(ModelError, match="finite"):
        DHModel(joints=(Joint("q1"), Joint("q2")), nominal=np.full(16, np.nan))
    with pytest.raises(ModelError, match="unique"):
        CPCModel(joints=(Joint("q1"), Joint("q1")), nominal=np.zeros(21))
    with pytest.raises(ModelError, match="lower limit"):
        Joint("q1", "revolute", 1.0, -1.0)
    with pytest.raises(ModelError, match="shape"):
        robots.planar_2r().fk(None, np.zeros(3))
    with pytest.raises(ModelError, match="HayatiModel"):
        DHModel(joints=(Joint("q1"), Joint("q2")), nominal=np.zeros(16), forms=("hayati",))
    with pytest.raises(ModelError, match="unknown robot"):
        robots.robot("nope")
    assert isinstance(robots.puma560_mcpc(), MCPCModel)


def test_models_modules_import_one_way() -> None:
    """Issue 9: the import cycles inside calib.models (_base -> _program -> _cpc -> _base, _urdf <-> _convert,
    closed by imports inside functions) are gone: the graph of every import, at any depth, is acyclic."""
    import ast
    from graphlib import CycleError, TopologicalSorter
    from pathlib import Path

    package = Path(__file__).resolve().parents[1] / "calib" / "models"
    graph: dict[str, set[str]] = {}
    for path in package.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("calib.models."):
                deps.add(node.module.rsplit(".", 1)[1])
        graph[path.stem] = deps
    try:
        order = list(TopologicalSorter(graph).static_order())
    except CycleError as exc:
        pytest.fail(f"calib.models imports in a cycle: {exc.args[1]}")
    assert order.index("_program") < order.index("_base") < order.index("_cpc")
