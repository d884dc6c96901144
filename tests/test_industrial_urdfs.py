"""Every convention on every serial robot a URDF describes (issue 9): the industrial URDFs of rtb-data
(ABB IRB140, KUKA KR16/KR120/KR210/iiwa, PUMA 560, AL5D, and its Franka Panda xacro through the xacro
package) and the shared UR10, and random robots with joint axes along every sign. rtb-data has no
Staubli arm.

Each convention converts (the converters place the frames away from its singularity and say so),
reproduces the URDF's FK to 1e-10 for the URDF's own joint readings, survives model.json, exports a URDF
with the same FK in yourdfpy, and identifies a simulated cell to the noise floor.
"""

from __future__ import annotations

import importlib.util
import io
import warnings
from pathlib import Path

import numpy as np
import pytest
import yourdfpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calib import se3
from calib.cell import new_cell
from calib.identify import calibrate_cell, run_to_json
from calib.models import (
    CONVENTIONS,
    Joint,
    URDFModel,
    convert,
    max_fk_difference,
    model_from_dict,
    model_to_dict,
    random_configurations,
    urdf_from_model,
    urdf_model_from_urdf,
)
from calib.sim import noise_preset, perturb_parameters, random_placement, random_tool

_SPEC = importlib.util.find_spec("rtbdata")
RTB_XACRO = Path(_SPEC.origin).parent / "xacro" if _SPEC and _SPEC.origin else None
SHARED_UR10 = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "ur10-figaroh" / "urdf" / "ur10_robot.urdf"

#: (label, path, base link, tool link); the rtb-data paths are relative to its xacro directory.
ROBOTS = [
    ("irb140", "abb_irb140_description/urdf/irb140.urdf", "base_link", "tool0"),
    ("irb140QT", "abb_irb140_description/urdf/irb140QT.urdf", "base_link", "tool0"),
    ("kr16_2", "kuka_description/kuka_kr16/urdf/kr16_2.urdf", "base_link", "tool0"),
    ("kr120r2500pro", "kuka_description/kuka_kr120/urdf/kr120r2500pro.urdf", "base_link", "tool0"),
    ("kr210l150", "kuka_description/kuka_kr210/urdf/kr210l150.urdf", "base_link", "tool0"),
    ("lbr_iiwa_14_r820", "kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf", "base_link", "tool0"),
    ("puma560", "unimation_puma560_description/urdf/puma560_robot.urdf", "link1", "link7"),
    ("al5d", "lynxmotion_al5d_description/urdf/al5d_robot.urdf", "base", "link4"),
    ("panda", "qut_frankie_description/robots/panda_arm.urdf.xacro", "panda_link0", "panda_link8"),
    ("ur10", str(SHARED_UR10), "base_link", "tool0"),
]
#: Robots with nominally parallel consecutive axes, where D-H cannot represent a tilt between them.
PARALLEL = {"irb140", "irb140QT", "kr16_2", "kr120r2500pro", "kr210l150", "puma560", "al5d", "ur10"}


def _urdf_text(label: str) -> str:
    _, rel, _, _ = next(r for r in ROBOTS if r[0] == label)
    if label == "ur10":
        if not SHARED_UR10.exists():
            pytest.skip("shared UR10 data set not present")
        return SHARED_UR10.read_text()
    if RTB_XACRO is None:
        pytest.skip("rtb-data is not installed (pip install rtb-data)")
    if not rel.endswith(".xacro"):
        return (RTB_XACRO / rel).read_text()
    xacro = pytest.importorskip("xacro")
    # rtb-data ships the Franka Panda as xacro; $(find PKG) needs a ROS package index, so it is resolved here.
    package = rel.split("/")[0]
    doc = xacro.parse((RTB_XACRO / rel).read_text().replace(f"$(find {package})", str(RTB_XACRO / package)))
    xacro.process_doc(doc)
    return doc.toxml()


def _nominal(label: str) -> tuple[str, URDFModel, str, str]:
    _, _, base, tool = next(r for r in ROBOTS if r[0] == label)
    text = _urdf_text(label)
    return text, urdf_model_from_urdf(text, base, tool), base, tool


def _yourdfpy_fk(urdf_text: str, joint_names: tuple[str, ...], qs: np.ndarray) -> np.ndarray:
    """world-to-tool0 FK of the chain as yourdfpy parses it, composed joint by joint with yourdfpy's own
    joint kinematics (its scene graph, through trimesh, snaps transforms within ~1e-8 of the identity to
    the identity, such as the 1.8e-9 rad BASE tilt of the PUMA URDF's rounded pi/2 angles)."""
    u = yourdfpy.URDF.load(io.StringIO(urdf_text), load_meshes=False, build_scene_graph=False)
    by_child = {j.child: j for j in u.robot.joints}
    chain = []
    link = "tool0"
    while link != "world":
        chain.append(by_child[link])
        link = by_child[link].parent
    chain.reverse()
    out = np.empty((len(qs), 4, 4))
    for k, q in enumerate(qs):
        readings = dict(zip(joint_names, q, strict=True))
        T = np.eye(4)
        for joint in chain:
            T = T @ u._forward_kinematics_joint(joint, q=readings.get(joint.name))[0]
        out[k] = T
    return out


def _check_convention(nominal: URDFModel, convention: str, qs: np.ndarray) -> None:
    """Converts, FK equal to 1e-10 (m and rad), regular, through model.json, and exported FK in yourdfpy.

    D-H alone is allowed 2e-9: it treats axes within 1e-9 rad of parallel as parallel (beyond that the
    common normal runs off to 1e9 link lengths), so it drops such a tilt, as the AL5D URDF's rounded
    pi/2 angles give one (5.9e-10 rad); the other conventions represent it exactly."""
    tol = 2e-9 if convention == "dh" else 1e-10
    model = convert(nominal, convention)
    dp, dr = max_fk_difference(nominal, model, qs)
    assert dp < tol and dr < tol, (convention, dp, dr)
    # The URDF model keeps the URDF's own roll-pitch-yaw, D-H its parallel-axes limitation, and Hayati's
    # model uses the D-H form after a prismatic joint (its prismatic form is not converted to).
    prismatic_links = {f"link{i + 1}" for i, j in enumerate(nominal.joints) if j.kind == "prismatic"}
    kinds = {s.kind for s in model.singularities(tol=0.1)
             if not (convention == "hayati" and s.kind == "dh_parallel" and s.block in prismatic_links)}
    assert kinds <= {"urdf": {"euler_gimbal"}, "dh": {"dh_parallel"}}.get(convention, set()), (convention, kinds)
    back = model_from_dict(model_to_dict(model))
    assert back.placement.choices == model.placement.choices
    dp, dr = max_fk_difference(nominal, back, qs)
    assert dp < tol and dr < tol, (convention, "model.json", dp, dr)
    exported = _yourdfpy_fk(urdf_from_model(model), model.joint_names, qs)
    assert np.abs(exported - nominal.fk(None, qs)).max() < tol, convention


@pytest.mark.parametrize("label", [r[0] for r in ROBOTS])
def test_every_convention_converts_round_trips_and_exports(label: str) -> None:
    _, nominal, _, _ = _nominal(label)
    qs = random_configurations(nominal, 12, np.random.default_rng(3))
    for convention in CONVENTIONS:
        _check_convention(nominal, convention, qs)


def test_kuka_frame_choices_are_stated() -> None:
    """The KR16's first and last axes point against the world z and the tool's z (CPC), and its link 2
    frame has x along joint 4's axis (MCPC): the models flip and turn those frames and say so."""
    _, nominal, _, _ = _nominal("kr16_2")
    cpc = convert(nominal, "cpc")
    assert cpc.placement.senses == (-1, 1, 1, 1, 1, -1)
    assert np.all(cpc.motion_axes()[:, 2] == [-1, 1, 1, 1, 1, -1])
    assert any(c.startswith("base: joint joint_a1's axis points against the world z") for c in cpc.placement.choices)
    mcpc = convert(nominal, "mcpc")
    assert any(c.startswith("link2: x turned by") for c in mcpc.placement.choices)


#: Rows of the simulated cells. With t ~ 30 parameters from 6m equations the held-out RMS exceeds the floor
#: by about sqrt(1 + t / 6m), a random excess with a relative spread of sqrt(2 / t): for m = 40 that is
#: 1.06 +- 0.05 (1.03 to 1.18 over six seeds), for m = 60 1.04 +- 0.03, so 1.15 tests the model, not the
#: draw. 200 verification rows make the floor itself vary by a few per cent only (20 rows: 10 %).
N_CALIBRATION = 60
N_VERIFICATION = 200


def _simulated_cell(label: str, seed: int, noise_name: str = "II", T_tool_marker: np.ndarray | None = None):
    """A pose cell of the URDF robot: joint origins perturbed by up to 1 mm / 2 mrad, unknown base and
    tool, Type II noise (0.1 mm, 0.5 mrad) by default, N_CALIBRATION and N_VERIFICATION rows. Returns
    the cell and the noise floor: the true robot's position RMS on the verification rows. The measured
    frame is a random one near the tool link unless `T_tool_marker` places it."""
    text, nominal, base, tool = _nominal(label)
    rng = np.random.default_rng(seed)
    true = perturb_parameters(nominal, rng, length_m=0.001, angle_rad=0.002)
    T_world_base, marker = random_placement(rng), random_tool(rng)
    T_tool_marker = marker if T_tool_marker is None else T_tool_marker
    qs = random_configurations(nominal, N_CALIBRATION + N_VERIFICATION, rng)
    exact = T_world_base @ nominal.fk(true, qs) @ T_tool_marker
    noise = noise_preset(noise_name)
    measured = noise.apply_to_poses(exact, rng)
    ver = slice(N_CALIBRATION, None)
    floor = float(np.sqrt(np.mean(np.sum((measured[ver, :3, 3] - exact[ver, :3, 3]) ** 2, axis=1))))
    cell = new_cell(name=f"{label} (simulated)", kind="pose", q=qs, positions=measured[:, :3, 3],
                    quaternions=se3.quat_from_matrix(measured),
                    splits=["calibration"] * N_CALIBRATION + ["verification"] * N_VERIFICATION,
                    urdf=text, base_link=base, tool_link=tool,
                    config={"measurement": {"noise": {"position_m": noise.position_std_m or 1e-6,
                                                      "orientation_rad": noise.orientation_std_rad or 1e-6}}})
    return cell, floor


@pytest.mark.parametrize("label", [r[0] for r in ROBOTS])
def test_identification_reaches_the_noise_floor(label: str) -> None:
    """CPC, MCPC and Hayati reach the floor within 1.15 (see N_CALIBRATION for the expected excess); D-H
    does too where no consecutive axes are parallel."""
    cell, floor = _simulated_cell(label, seed=7)
    conventions = ["cpc", "mcpc", "hayati", *([] if label in PARALLEL else ["dh"])]
    for convention in conventions:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the solver's conditioning warnings are not the subject here
            run = calibrate_cell(cell, convention=convention, cross_validation="never")
        ratio = run.verification_after.summary()["position_rms_m"] / floor
        assert ratio <= 1.15, (label, convention, ratio)


# --------------------------------------------------------------------------------------------------
# Random robots with joint axes along every sign.

_AXES = [np.array(v, dtype=float) for v in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))]


@st.composite
def _axis_robots(draw: st.DrawFn) -> URDFModel:
    """A URDF joint-origin robot of 2 to 6 joints: each axis one of +-x, +-y, +-z, origins random
    (lengths within 0.4 m, rotations multiples of 90 deg, as URDFs of industrial arms have them)."""
    n = draw(st.integers(2, 6))
    kinds = draw(st.lists(st.sampled_from(["revolute", "revolute", "prismatic"]), min_size=n, max_size=n))
    axes = [_AXES[draw(st.integers(0, 5))] for _ in range(n)]
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    blocks = [np.zeros(6)]
    for _ in range(n):
        blocks.append(np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.integers(-2, 3, 3) * np.pi / 2, [0.0]]))
    blocks.append(np.concatenate([rng.uniform(-0.1, 0.1, 3), rng.integers(-2, 3, 3) * np.pi / 2]))
    joints = tuple(Joint(f"j{i + 1}", k, -np.pi, np.pi) if k == "revolute" else Joint(f"j{i + 1}", k, -0.3, 0.3)
                   for i, k in enumerate(kinds))
    return URDFModel(joints=joints, nominal=np.concatenate(blocks), axes=np.array(axes))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_axis_robots())
def test_random_axis_robots_convert_round_trip_and_export(nominal: URDFModel) -> None:
    qs = random_configurations(nominal, 6, np.random.default_rng(0))
    for convention in CONVENTIONS:
        _check_convention(nominal, convention, qs)


@pytest.mark.parametrize(("label", "turn"), [("kr16_2", se3.rot_x(np.pi)), ("kr210l150", se3.rot_x(np.pi / 2))])
def test_measured_frame_turned_from_the_tool_still_reaches_the_floor(label: str, turn: np.ndarray) -> None:
    """A board facing the flange (z against the tool's) or turned by 90 deg: the converters place the TOOL
    for the measured frame the calibration poses fit (CPC's b_z = -1 otherwise, and a held b component
    near 0 that left the KR210's CPC tool a direction short: 1.34x the floor before)."""
    cell, floor = _simulated_cell(label, seed=3, T_tool_marker=turn @ se3.translation([0.01, 0.02, 0.05]))
    for convention in ("cpc", "mcpc", "hayati"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run = calibrate_cell(cell, convention=convention, cross_validation="never")
        ratio = run.verification_after.summary()["position_rms_m"] / floor
        assert ratio <= 1.15, (label, convention, ratio)
        if label == "kr16_2" and convention == "cpc":
            assert any("the measured frame's z points against joint 6's axis" in c
                       for c in run.model.placement.choices), run.model.placement.choices


@pytest.mark.parametrize("convention", ["cpc", "mcpc", "hayati"])
def test_noise_free_identification_is_exact_through_placed_frames(convention: str) -> None:
    """KR210 (Hayati: fixed TOOL rotation; MCPC: turned x axes) and KR16 (CPC: flipped senses), noise-free:
    the identified robot predicts the verification poses to 1e-8 m (the solver's tolerance)."""
    cell, _ = _simulated_cell("kr16_2" if convention == "cpc" else "kr210l150", seed=5, noise_name="none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = calibrate_cell(cell, convention=convention, cross_validation="never")
    assert run.model.placement.choices
    assert run.verification_after.summary()["position_rms_m"] < 1e-8


def test_dh_on_parallel_axes_says_so_first_and_auto_names_its_choice() -> None:
    """Issue 9: `--model dh` on the KR16 (joints 2 and 3 parallel) states the D-H limitation as its first
    warning and in model_choice; `auto` names CPC, why, and the frames it placed."""
    cell, floor = _simulated_cell("kr16_2", seed=11)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dh = run_to_json(calibrate_cell(cell, convention="dh", cross_validation="never"))
    choice = dh["model_choice"]
    assert choice["convention"] == "dh" and choice["requested"] == "dh"
    assert choice["warnings"][0].startswith("D-H cannot represent a tilt between parallel joint axes (joints 2 and 3")
    assert choice["warnings"][0] in dh["warnings"]
    assert dh["verification"]["after"]["position_rms_m"] > 2 * floor  # what the warning is about
    auto = run_to_json(calibrate_cell(cell, convention="auto", cross_validation="never"))["model_choice"]
    assert auto["convention"] == "cpc" and auto["requested"] == "auto" and auto["warnings"] == []
    assert auto["reason"].startswith("auto picked CPC") and len(auto["frame_choices"]) == 2


def test_placed_frames_keep_the_analytic_jacobian_exact() -> None:
    """Flipped senses (KR16 CPC), a fixed TOOL rotation (KR210 D-H) and a fixed BASE rotation (MCPC of a
    robot whose first axis is the world x): the analytic identification Jacobian equals central
    differences (rtol 1e-6, the step-size error of 1e-6 steps on unit-scale parameters)."""
    from calib.identify import pose_jacobian, pose_jacobian_central

    _, kr16, _, _ = _nominal("kr16_2")
    _, kr210, _, _ = _nominal("kr210l150")
    sideways = URDFModel(joints=(Joint("a"), Joint("b"), Joint("c")),
                         nominal=np.concatenate([np.zeros(6), [0, 0, 0.3, 0, 0, 0, 0], [0.4, 0, 0, 0, 0, 0, 0],
                                                 [0.3, 0, 0, 0, 0, 0, 0], [0.1, 0, 0, 0, 0, 0]]),
                         axes=np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    models = [convert(kr16, "cpc"), convert(kr210, "dh"), convert(sideways, "mcpc")]
    assert models[0].placement.senses and models[1].placement.tool_rotation is not None
    assert models[2].placement.base_rotation is not None
    for model in models:
        qs = random_configurations(model, 5, np.random.default_rng(4))
        J = pose_jacobian(model, model.nominal, qs)
        np.testing.assert_allclose(J, pose_jacobian_central(model, model.nominal, qs), rtol=1e-6, atol=1e-8)


def test_result_placement_rebuilds_the_identified_model() -> None:
    """model_choice.placement in the result JSON, with the parameters, gives back the identified robot."""
    cell, _ = _simulated_cell("kr16_2", seed=3, T_tool_marker=se3.rot_x(np.pi) @ se3.translation([0.0, 0.0, 0.05]))
    run = calibrate_cell(cell, convention="cpc", cross_validation="never")
    result = run_to_json(run)
    rebuilt = model_from_dict({"format": "robocal-model/1", "convention": result["model"],
                               "joints": [{"name": j.name, "type": j.kind, "lower": j.lower, "upper": j.upper}
                                          for j in run.model.joints],
                               "placement": result["model_choice"]["placement"],
                               "parameters": {p["name"]: p["identified"] for p in result["parameters"]}})
    qs = random_configurations(run.model, 5, np.random.default_rng(0))
    dp, dr = max_fk_difference(rebuilt, run.model, qs, params_b=run.after.params)
    assert dp < 1e-12 and dr < 1e-12
    assert rebuilt.placement.tool_rotation is not None
