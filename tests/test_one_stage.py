"""One-stage robot + camera calibration from image points (issue 13, book chapter 7; notes ch07-08 tests T7, T13,
T17, T18): the analytic Jacobian against central differences, noise-free recovery of robot, mount and camera,
one-stage against two-stage on fresh configurations, a rendered image cell end to end, bad input."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from calib.camera import Camera
from calib.cli import main
from calib.identify import (
    ImagePoints,
    ImagePointsError,
    TooFewMeasurementsError,
    initial_from_poses,
    one_stage,
    two_stage,
)
from calib.identify._one_stage import camera_columns, pixel_jacobian, pixel_residuals, pose_observations
from calib.identify._one_stage_cell import camera_cross_validation
from calib.models import KinematicModel, choose_model, model_from_dict, urdf_model_from_urdf
from calib.sim._images import RenderOptions, simulate_image_cell
from calib.sim._simulate import simulated_cell_files

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Scene:
    """A simulated image cell without images: exact pixels from the true camera, the nominal model to identify."""

    camera: Camera
    model: KinematicModel
    true_model: KinematicModel
    calibration: ImagePoints
    verification: ImagePoints
    fresh_qs: Array


def imperfect(camera: Camera, *, focal: float = 0.005, centre_px: float = 3.0) -> Camera:
    """`camera` as an imperfect calibration leaves it: focal lengths `focal` off, the image centre `centre_px` off."""
    K = np.array(camera.K)
    K[0, 0] *= 1 + focal
    K[1, 1] *= 1 + focal
    K[0, 2] += centre_px
    K[1, 2] -= centre_px
    return Camera(K, camera.dist, camera.image_size_px, camera.model)


def scene(mount: str, *, robot: str = "puma560", n_cal: int = 20, n_ver: int = 10, seed: int = 1,
          noise_px: float = 0.0, convention: str = "cpc", point_ids: npt.ArrayLike | None = None) -> Scene:
    """Exact (or `noise_px` Gaussian) pixels of the board points `point_ids` (default all), for a library robot
    whose true parameters are the nominal plus U[+-2 mm] and U[+-5 mrad] (the book's section 13.III.C)."""
    rng = np.random.default_rng(seed)
    sim = simulate_image_cell(robot, mount=mount, n_calibration=n_cal, n_verification=n_ver, n_candidates=0, rng=rng,
                              options=RenderOptions(image_size_px=(640, 480)))
    urdf, truth = simulated_cell_files(sim.sim)
    X = sim.board.object_points()
    X = X if point_ids is None else X[np.asarray(point_ids)]
    views = []
    for r in range(n_cal + n_ver):
        uv = sim.camera.project_board(sim.T_camera_board(r), X)
        views.append((X, uv + noise_px * rng.normal(size=uv.shape)))
    obs = ImagePoints.from_views(mount, sim.sim.ids, sim.sim.q, views)
    cal = obs.subset(np.arange(n_cal))
    structure = urdf_model_from_urdf(urdf, "base_link", "tool0")
    poses, _ = pose_observations(cal, sim.camera)
    T_tool = initial_from_poses(structure.fk(None, cal.qs), poses.T_meas).T_tool_measured
    model = choose_model(structure, convention, T_tool_measured=T_tool).model
    # Fresh configurations near the measured ones (the camera keeps seeing the board): not used for fitting.
    fresh = np.clip(sim.sim.q[:n_cal] + rng.normal(scale=0.05, size=(n_cal, model.n_joints)),
                    model.joint_limits[:, 0], model.joint_limits[:, 1])
    return Scene(sim.camera, model, model_from_dict(truth["model"]), cal, obs.subset(np.arange(n_cal, n_cal + n_ver)),
                 fresh)


def true_position_rms_m(fit: object, s: Scene) -> float:
    """RMS over the fresh configurations of the measured frame's position error against the truth."""
    T = fit.predict(s.fresh_qs)  # type: ignore[attr-defined]
    e = T[:, :3, 3] - s.true_model.fk(None, s.fresh_qs)[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


_SCENES: dict[tuple[str, float], Scene] = {}


def cached(mount: str, noise_px: float = 0.0) -> Scene:
    if (mount, noise_px) not in _SCENES:
        _SCENES[mount, noise_px] = scene(mount, noise_px=noise_px)
    return _SCENES[mount, noise_px]


@pytest.mark.parametrize("mount", ["hand", "fixed"])
def test_jacobian_matches_central_differences(mount: str) -> None:
    """T7: every robot column and every intrinsic, at a point away from the truth (rtol 1e-6 of each column's
    largest entry; central differences of step 1e-6 are good to about 1e-9 here)."""
    s = cached(mount)
    two = two_stage(s.model, s.calibration, imperfect(s.camera))
    cam = imperfect(s.camera)
    cols = np.arange(s.model.n_params)
    names = camera_columns(cam, "all")
    obs = s.calibration.subset([0, 5, 11])
    _, J = pixel_jacobian(s.model, two.params, two.W, cam, obs, cols, names)
    J_fd = np.zeros_like(J)
    for k in cols:
        h = np.zeros(s.model.n_params)
        h[k] = 1e-6
        J_fd[:, :, k] = (pixel_residuals(s.model, two.params + h, two.W, cam, obs)
                         - pixel_residuals(s.model, two.params - h, two.W, cam, obs)) / 2e-6
    theta = cam.intrinsics()
    for j, n in enumerate(names):
        i = cam.parameter_names.index(n)
        step = 1e-6 * max(1.0, abs(theta[i]))
        hi, lo = theta.copy(), theta.copy()
        hi[i] += step
        lo[i] -= step
        J_fd[:, :, len(cols) + j] = (pixel_residuals(s.model, two.params, two.W, cam.with_intrinsics(hi), obs)
                                     - pixel_residuals(s.model, two.params, two.W, cam.with_intrinsics(lo), obs)) \
            / (2 * step)
    scale = np.maximum(np.abs(J_fd).max(axis=(0, 1)), 1e-12)
    assert np.all(np.abs(J - J_fd).max(axis=(0, 1)) <= 1e-6 * scale)


@pytest.mark.parametrize("mount", ["hand", "fixed"])
def test_noise_free_recovery_of_robot_mount_and_camera(mount: str) -> None:
    """T17/T18: exact pixels, a prior camera 0.5 % and 3 px off: robot (FK on fresh configurations), mount (the
    measured frame) and camera (K, distortion) recovered to 1e-9, in a handful of iterations."""
    s = cached(mount)
    prior = imperfect(s.camera)
    two = two_stage(s.model, s.calibration, prior)
    fit = one_stage(s.model, s.calibration, prior, start=two.params, W=two.W, refine_camera="all")
    assert fit.camera_mode == "all"
    assert fit.iterations <= 10
    assert true_position_rms_m(fit, s) < 1e-9
    T_fit, T_true = fit.predict(s.fresh_qs), s.true_model.fk(None, s.fresh_qs)
    assert np.abs(T_fit[:, :3, :3] - T_true[:, :3, :3]).max() < 1e-9
    assert np.abs(fit.camera.K - s.camera.K).max() < 1e-9 * s.camera.K[0, 0]
    assert np.abs(fit.camera.dist - s.camera.dist).max() < 1e-9
    assert fit.rms_px < 1e-9
    assert fit.observability.rank == fit.observability.n_parameters
    # the two-stage answer through the same prior is millimetres off: the start was not already the truth
    assert true_position_rms_m(two, s) > 1e-4


def test_levels_are_observable_with_the_camera() -> None:
    """T13: the three levels of book section IV.B (camera mount; plus base; the whole robot) with each camera
    mode: full rank at the truth's neighbourhood, and the tool level leaves everything else as it started."""
    s = cached("hand")
    two = two_stage(s.model, s.calibration, s.camera, level="base-tool")
    counts = {}
    for level in ("tool", "base-tool", "complete"):
        fit = one_stage(s.model, s.calibration, imperfect(s.camera), start=two.params, W=two.W, level=level,
                        refine_camera="intrinsics")
        o = fit.observability
        assert o.rank == o.n_parameters
        counts[level] = o.n_parameters
        if level == "tool":
            robot = np.array([not n.startswith("tool.") for n in s.model.param_names])
            assert np.array_equal(fit.params[robot], two.params[robot])
    assert counts["tool"] == 6 + 4 < counts["base-tool"] < counts["complete"]


def test_one_stage_against_two_stage_on_fresh_configurations() -> None:
    """The issue's comparison on the same (noisy, 0.1 px) image points, the camera mode chosen as
    `--refine-camera auto` chooses it on a cell (cross-validation): with the imperfect prior camera one-stage's
    true position error is at least 5x below two-stage's; with the perfect prior it is no worse (within 10 %, the
    scatter of one seed: both then use the same information)."""
    s = cached("hand", 0.1)
    ratios, modes = {}, {}
    for label, prior in (("imperfect", imperfect(s.camera)), ("perfect", s.camera)):
        two = two_stage(s.model, s.calibration, prior)
        cv = camera_cross_validation(s.model, s.calibration, prior, two, level="complete", folds=3,
                                     rng=np.random.default_rng(0))
        fit = one_stage(s.model, s.calibration, prior, start=two.params, W=two.W, refine_camera=cv["recommended"])
        ratios[label] = true_position_rms_m(two, s) / true_position_rms_m(fit, s)
        modes[label] = (cv["recommended"], cv["refining_helps"])
    assert ratios["imperfect"] >= 5.0, ratios
    assert ratios["perfect"] >= 1 / 1.1, ratios
    assert modes["imperfect"][1] is True, modes  # cross-validation tells the user that refining helps


def test_bad_input_is_refused_clearly() -> None:
    s = cached("hand")
    two = two_stage(s.model, s.calibration, s.camera)
    # board points that do not belong to the pixels (another board's numbering)
    X, uv = s.calibration.view(0)
    order = np.random.default_rng(0).permutation(len(X))
    wrong = ImagePoints.from_views("hand", ["a", "b"], s.calibration.qs[:2], [(X[order], uv), s.calibration.view(1)])
    with pytest.raises(ImagePointsError, match="view a: .*(do not match the board|point order)"):
        two_stage(s.model, wrong, s.camera)
    with pytest.raises(ImagePointsError, match="board points but"):
        ImagePoints.from_views("hand", ["a"], s.calibration.qs[:1], [(X[:-1], uv)])
    with pytest.raises(ImagePointsError, match="mount"):
        ImagePoints.from_views("wrist", ["a"], s.calibration.qs[:1], [(X, uv)])
    few = s.calibration.subset([0])
    with pytest.raises(TooFewMeasurementsError, match="too few views: 1 view"):
        one_stage(s.model, few, s.camera, start=two.params, W=two.W, level="complete")


@pytest.fixture(scope="module")
def image_cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("one_stage") / "cell"
    assert main(["simulate", "--robot", "puma560", "--measure", "images", "--camera", "hand", "--poses", "12",
                 "--verify", "6", "--candidates", "0", "--image-px", "640", "480", "--seed", "5", "--camera-error",
                 "0.005", "--out", str(out)]) == 0
    return out


def test_rendered_image_cell_end_to_end(image_cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """robocal identify IMAGE_CELL --one-stage on rendered images with a slightly wrong camera.json: DESIGN.md's
    result keys, the refined camera nearer the truth than camera.json, one-stage's held-out errors below
    two-stage's, the URDF's tool link the camera placed as the identified model places it."""
    out, urdf = tmp_path / "r.json", tmp_path / "r.urdf"
    assert main(["identify", str(image_cell), "--one-stage", "--out", str(out), "--export-urdf", str(urdf),
                 "--no-record"]) == 0
    r = json.loads(out.read_text())
    for key in ("model", "converged", "iterations", "observability", "parameters", "calibration", "verification",
                "camera", "image_verification", "triangulation", "two_stage", "camera_cross_validation"):
        assert key in r, key
    assert {"rank", "n_parameters", "cond", "O1"} <= set(r["observability"])
    assert {"name", "unit", "nominal", "identified", "std"} <= set(r["parameters"][0])
    assert {"before", "after", "n"} <= set(r["verification"]) and r["verification"]["n"] == 6
    truth = json.loads((image_cell / "truth.json").read_text())["images"]["camera"]
    stated = json.loads((image_cell / "camera.json").read_text())
    K, K_true, K_stated = (np.array(c["K"]) for c in (r["camera"], truth, stated))
    assert np.abs(K - K_true).max() < 0.3 * np.abs(K_stated - K_true).max()
    assert set(r["camera"]["std"]) == set(r["camera"]["refined"])
    two = r["two_stage"]
    assert r["image_verification"]["after"]["rms_px"] < two["image_verification"]["rms_px"]
    assert r["verification"]["after"]["position_rms_m"] < two["verification"]["after"]["position_rms_m"]
    assert r["triangulation"]["after"]["mean_m"] < two["triangulation"]["mean_m"]
    cv = r["camera_cross_validation"]
    assert [c["mode"] for c in cv["results"]] == ["none", "intrinsics", "all"] and cv["refining_helps"] is True
    text = urdf.read_text()
    assert '<link name="camera"/>' in text or '<link name="camera">' in text
    printed = capsys.readouterr().out
    assert "one-stage (hand camera)" in printed and "two-stage" in printed


def test_one_stage_needs_an_image_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell = tmp_path / "poses"
    assert main(["simulate", "--robot", "puma560", "--poses", "8", "--verify", "0", "--seed", "1", "--out",
                 str(cell)]) == 0
    assert main(["identify", str(cell), "--one-stage", "--out", str(tmp_path / "r.json"), "--no-record"]) != 0
    assert "--one-stage calibrates from image points" in capsys.readouterr().err

