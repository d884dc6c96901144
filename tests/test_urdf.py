"""URDF in and out: exported URDFs reproduce the model's FK in yourdfpy; URDFs read back exactly."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from calib.errors import ModelError
from calib.models import CONVENTIONS, convert, max_fk_difference, robots, urdf_from_model, urdf_model_from_urdf
from tests.helpers import random_dh_model, random_qs

SHARED_UR10 = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh" / "urdf" / "ur10_robot.urdf"


def _yourdfpy_fk(urdf_text: str, joint_names: tuple[str, ...], qs: np.ndarray) -> np.ndarray:
    u = yourdfpy.URDF.load(io.StringIO(urdf_text), load_meshes=False)
    out = []
    for q in qs:
        u.update_cfg(dict(zip(joint_names, q, strict=True)))
        out.append(u.get_transform(frame_to="tool0", frame_from="world"))
    return np.array(out)


@pytest.mark.parametrize("key", list(robots.ROBOTS))
def test_exported_urdf_matches_fk_in_yourdfpy(key: str) -> None:
    model = robots.robot(key).nominal()
    qs = random_qs(model, 10, np.random.default_rng(2))
    expected = model.fk(None, qs)
    for convention in CONVENTIONS:
        try:
            m = convert(model, convention)
        except ModelError:
            continue
        text = urdf_from_model(m, name=key)
        got = _yourdfpy_fk(text, m.joint_names, qs)
        err = np.abs(got - expected).max()
        assert err < 1e-10, (convention, err)


def test_urdf_read_back_is_exact_and_keeps_limits() -> None:
    rng = np.random.default_rng(8)
    model = random_dh_model("RRPRRR", rng)
    qs = random_qs(model, 20, rng)
    exact = urdf_model_from_urdf(urdf_from_model(model), "world", "tool0")
    dp, dr = max_fk_difference(exact, model, qs)
    assert dp < 1e-12 and dr < 1e-12
    assert exact.joint_names == model.joint_names
    np.testing.assert_array_equal(exact.joint_limits, model.joint_limits)
    assert [j.kind for j in exact.joints] == [j.kind for j in model.joints]


def test_chain_between_inner_links_folds_fixed_joints() -> None:
    model = robots.puma560_cpc_nominal()
    text = urdf_from_model(model)
    chain = urdf_model_from_urdf(text, "base_link", "tool0")
    qs = random_qs(model, 10, np.random.default_rng(1))
    S0 = model.shapes(model.nominal)[0]
    np.testing.assert_allclose(S0 @ chain.fk(None, qs), model.fk(None, qs), atol=1e-12)


def test_urdf_errors_name_the_problem(tmp_path: Path) -> None:
    text = urdf_from_model(robots.planar_2r())
    with pytest.raises(ModelError, match="base link 'nope' is not in the URDF; its links are: base_link"):
        urdf_model_from_urdf(text, "nope", "tool0")
    with pytest.raises(ModelError, match="does not descend"):
        urdf_model_from_urdf(text, "tool0", "base_link")
    with pytest.raises(ModelError, match="does not exist"):
        urdf_model_from_urdf(tmp_path / "missing.urdf", "a", "b")
    bad = tmp_path / "bad.urdf"
    bad.write_text("garbage, not xml")
    with pytest.raises(ModelError, match="cannot read URDF"):
        urdf_model_from_urdf(bad, "a", "a")


@pytest.mark.realdata
@pytest.mark.skipif(not SHARED_UR10.exists(), reason="shared UR10 data set not present")
def test_shared_ur10_urdf_loads_and_round_trips() -> None:
    model = urdf_model_from_urdf(SHARED_UR10, "base_link", "wrist_3_link")
    assert model.n_joints == 6 and model.complete_count() == 30
    assert model.independent_mask().sum() == 30
    qs = random_qs(model, 10, np.random.default_rng(0))
    u = yourdfpy.URDF.load(str(SHARED_UR10), load_meshes=False)
    for q in qs:
        u.update_cfg(dict(zip(model.joint_names, q, strict=True)))
        np.testing.assert_allclose(u.get_transform("wrist_3_link", "base_link"), model.fk(None, q), atol=1e-12)
    for convention in ("cpc", "dh", "hayati", "mcpc"):
        other = convert(model, convention)
        dp, dr = max_fk_difference(model, other, qs)
        assert dp < 1e-10 and dr < 1e-10


_LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def _joint(name: str, parent: str, child: str) -> str:
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>{_LIMIT}</joint>')


def test_closed_loop_and_branching_urdfs_are_named() -> None:
    """Issue 9: a loop-closing joint used to be walked as if serial (the cell then asked for a column named
    after it); a second parent of a chain link is now named, and a tool link off the chain lists the ends."""
    links = "".join(f'<link name="{n}"/>' for n in ("base_link", "a", "b", "tool0", "finger"))
    serial = _joint("j1", "base_link", "a") + _joint("j2", "a", "b") + _joint("j3", "b", "tool0")
    loop = f'<robot name="r">{links}{serial}{_joint("loop", "base_link", "b")}</robot>'
    with pytest.raises(ModelError, match=r"link 'b' has 2 parent joints \('j2' from 'a', 'loop' from 'base_link'\): "
                                         "the URDF describes a closed loop"):
        urdf_model_from_urdf(loop, "base_link", "tool0")
    branch = f'<robot name="r">{links}{serial}{_joint("grip", "a", "finger")}</robot>'
    assert urdf_model_from_urdf(branch, "base_link", "tool0").joint_names == ("j1", "j2", "j3")
    with pytest.raises(ModelError, match="does not descend from 'b' in the URDF; the chains from 'b' end at: tool0"):
        urdf_model_from_urdf(branch, "b", "finger")
    cycle = "".join((_joint("j1", "a", "b"), _joint("j2", "b", "a"), _joint("j3", "b", "tool0")))
    cycle = f'<robot name="r">{links}{cycle}</robot>'
    with pytest.raises(ModelError, match="the URDF's joints run in a cycle through link 'b' \\(joint 'j2'\\)"):
        urdf_model_from_urdf(cycle, "base_link", "tool0")
