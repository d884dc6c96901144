"""One-stage calibration of an image cell, its verification and its result JSON (book chapter 7, sections IV.E
and VI; `robocal identify IMAGE_CELL --one-stage`).

The board is detected in every measured row's image (calib.camera.detect, board.json); the two-stage answer
(each view's pose by PnP with camera.json's camera, then pose-based identification) starts the one-stage fit
(calib.identify._one_stage). "Before" is the one-stage fit of BASE and TOOL alone with the prior camera (the nominal
robot registered in the cell), as DESIGN.md section 4 defines it for pose cells.

Verification on the verification rows (section IV.E): in the image, the pixel error of every detected point
(per view: RMS), each fit through its own camera; in 3-D, (a) each board point triangulated from all
verification views with the identified robot and camera, against its known board coordinates, and (b) forward
pose verification: each view's PnP pose (through the refined camera) against the pose the identified robot
predicts. Cross-validation over the calibration views (folds of views) fits each camera mode and reports the
held-out pixel and pose errors, which tell whether refining the intrinsics helps on these data; with
--refine-camera auto its recommendation is the mode used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from calib import __version__, se3
from calib.camera import Camera, CameraFile, camera_json, detect, image_cell_setup
from calib.errors import CalibrationError
from calib.identify._error_stats import ErrorStats, pose_error_stats
from calib.identify._initial import initial_from_poses
from calib.identify._observations import Observations
from calib.identify._one_stage import ImagePoints, OneStage, one_stage, pose_observations, two_stage, view_poses
from calib.identify._solve import Identification
from calib.identify._verify import fold_indices
from calib.io import finite_or_none
from calib.models import KinematicModel, ModelChoice, choose_model

if TYPE_CHECKING:
    from calib.cell import Cell

Array = npt.NDArray[np.float64]

#: Cross-validation of the camera modes needs at least this many calibration views (folds of at least one view
#: and training sets that still calibrate).
MIN_VIEWS_FOR_CV = 8
CV_FOLDS = 5
#: Held-out pixel RMS within this fraction of the best counts as no better (cross-validation's own scatter).
SAME_HELD_OUT = 0.02


@dataclass(frozen=True, eq=False)
class OneStageRun:
    """Everything the one-stage calibration of an image cell produced.

    Attributes:
        cell_name: the cell's name.
        mount: "hand" or "fixed".
        choice: the kinematic model chosen (its `model` is the one identified).
        calibration, verification: the detected views of each split.
        two_stage: the two-stage answer at the same level (the start).
        before: the one-stage fit of BASE and TOOL alone.
        after: the one-stage fit at the asked level.
        camera_cv: cross-validation of the camera modes (`camera_cross_validation`), or None.
        skipped: rows whose board was not detected: id, split, status, message.
        notes: warnings in words.
    """

    cell_name: str
    mount: str
    choice: ModelChoice
    calibration: ImagePoints
    verification: ImagePoints
    two_stage: Identification
    before: OneStage
    after: OneStage
    camera_cv: dict[str, Any] | None
    skipped: list[dict[str, str]]
    notes: list[str]


def image_points_from_cell(cell: Cell, split: str) -> tuple[ImagePoints, list[dict[str, str]]]:
    """The detected board points of the measured rows of `split` (weight > 0) and the rows not detected.

    Raises:
        MeasurementError: not an image cell; an image of another size than camera.json's.
    """
    import cv2

    camera_file, board, mount = image_cell_setup(cell)
    assert cell.path is not None and cell.images is not None
    rows = [int(r) for r in cell.indices(split) if cell.weights[r] > 0]  # type: ignore[arg-type]
    ids, qs, views, skipped = [], [], [], []
    size = tuple(camera_file.camera.image_size_px)
    for r in rows:
        image = cv2.imread(str(cell.path / cell.images[r]), cv2.IMREAD_UNCHANGED)
        if image is None:
            skipped.append({"id": cell.ids[r], "split": split, "status": "unreadable",
                            "message": f"{cell.images[r]} is not an image OpenCV can read"})
            continue
        if (image.shape[1], image.shape[0]) != size:
            raise CalibrationError(f"{cell.images[r]} is {image.shape[1]}x{image.shape[0]} px but camera.json's camera "
                                   f"is {size[0]}x{size[1]}; give the camera.json of the camera that took the images")
        det = detect(image, board, name=cell.images[r])
        if not det.usable:
            skipped.append({"id": cell.ids[r], "split": split, "status": det.status, "message": det.message})
            continue
        ids.append(cell.ids[r])
        qs.append(cell.q[r])
        views.append((det.object_points, det.image_points))
    q = np.array(qs) if qs else np.zeros((0, cell.q.shape[1]))
    return ImagePoints.from_views(mount, ids, q, views), skipped


def image_errors(fit: OneStage | Identification, obs: ImagePoints, camera: Camera) -> dict[str, Any]:
    """The pixel error of every point of `obs` under `fit` seen through `camera`: RMS, max, and per view."""
    T = fit.predict(obs.qs)
    R, t = T[obs.pose_index, :3, :3], T[obs.pose_index, :3, 3]
    if obs.mount == "hand":
        p_cam = np.einsum("pji,pj->pi", R, obs.object_points - t)
    else:
        p_cam = np.einsum("pij,pj->pi", R, obs.object_points) + t
    e = np.linalg.norm(camera.project(p_cam) - obs.image_points, axis=1)
    per_view = [{"id": obs.ids[i], "n_points": int(np.sum(obs.pose_index == i)),
                 "rms_px": float(np.sqrt(np.mean(e[obs.pose_index == i] ** 2)))} for i in range(len(obs))]
    return {"n": len(obs), "n_points": obs.n_points, "rms_px": float(np.sqrt(np.mean(e**2))), "max_px": float(e.max()),
            "per_pose": per_view}


def pose_errors(fit: OneStage | Identification, obs: ImagePoints, camera: Camera) -> ErrorStats:
    """Forward pose verification: each view's PnP pose through `camera` against the pose `fit` predicts."""
    Ts, _ = view_poses(obs, camera)
    return pose_error_stats(Observations("pose", obs.ids, obs.qs, T_meas=Ts), fit.predict(obs.qs))


def triangulation_errors(fit: OneStage | Identification, obs: ImagePoints, camera: Camera) -> dict[str, Any]:
    """Book section IV.E's 3-D error: each board point seen in two or more views triangulated, in the board
    frame, from the rays of `camera` placed by `fit`'s predicted poses, against its known board coordinates.

    Returns:
        n_points (triangulated), mean_m, std_m, rms_m, max_m (None when no point is seen twice).
    """
    T = fit.predict(obs.qs)
    T_board_camera = T if obs.mount == "hand" else se3.inverse(T)
    rays = camera.backproject(obs.image_points)
    d = np.einsum("pij,pj->pi", T_board_camera[obs.pose_index, :3, :3], rays)
    c = T_board_camera[obs.pose_index, :3, 3]
    keys, inverse = np.unique(np.round(obs.object_points, 9), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # projectors orthogonal to each ray
    A = np.zeros((len(keys), 3, 3))
    b = np.zeros((len(keys), 3))
    np.add.at(A, inverse, P)
    np.add.at(b, inverse, np.einsum("pij,pj->pi", P, c))
    seen = np.bincount(inverse, minlength=len(keys)) >= 2
    if not seen.any():
        return {"n_points": 0, "mean_m": None, "std_m": None, "rms_m": None, "max_m": None}
    x = np.linalg.solve(A[seen], b[seen][..., None])[..., 0]
    e = np.linalg.norm(x - keys[seen], axis=1)
    return {"n_points": int(seen.sum()), "mean_m": float(e.mean()), "std_m": float(e.std()),
            "rms_m": float(np.sqrt(np.mean(e**2))), "max_m": float(e.max())}


def camera_cross_validation(model: KinematicModel, obs: ImagePoints, camera: Camera, start: Identification, *,
                            level: str, rng: np.random.Generator, folds: int = CV_FOLDS,
                            modes: tuple[str, ...] = ("none", "intrinsics", "all")) -> dict[str, Any]:
    """Does refining the intrinsics help? Each camera mode fitted on folds of the calibration views and judged
    on the views held out: their pixel RMS (through the fold's camera) and their pose error (PnP through the
    fold's camera against the fold's predicted pose).

    Returns:
        results (one per mode: mode, folds, held_out {rms_px, position_rms_m, orientation_rms_rad},
        in_sample_rms_px), recommended (the fewest camera parameters within SAME_HELD_OUT of the lowest
        held-out pixel RMS), refining_helps, rule (that rule in words), notes.
    """
    parts = fold_indices(len(obs), folds, rng)
    results, notes = [], []
    for mode in modes:
        sq_px, n_px, e_pose, in_sample = 0.0, 0, [], []
        try:
            for test in parts:
                train = np.setdiff1d(np.arange(len(obs)), test)
                fit = one_stage(model, obs.subset(train), camera, start=start.params, W=start.W, level=level,
                                refine_camera=mode)
                held = obs.subset(test)
                r = fit.residuals(held)
                sq_px += float(np.sum(r * r))
                n_px += held.n_points
                Ts, _ = view_poses(held, fit.camera)
                e_pose.append(se3.pose_error(Ts, fit.predict(held.qs)))
                in_sample.append(fit.rms_px)
        except CalibrationError as exc:
            notes.append(f"camera mode {mode!r} could not be cross-validated: {exc}")
            continue
        e = np.concatenate(e_pose)
        results.append({"mode": mode, "folds": len(parts),
                        "held_out": {"n": len(obs), "rms_px": float(np.sqrt(sq_px / n_px)),
                                     "position_rms_m": float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))),
                                     "orientation_rms_rad": float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))},
                        "in_sample_rms_px": float(np.sqrt(np.mean(np.square(in_sample))))})
    if not results:
        return {"results": [], "recommended": None, "refining_helps": None, "notes": notes}
    # Refining is worth its parameters only when it predicts held-out pixels clearly better: the fewest camera
    # parameters within SAME_HELD_OUT of the best (modes are ordered by their parameter count).
    best = min(r["held_out"]["rms_px"] for r in results)
    chosen = next(r for r in results if r["held_out"]["rms_px"] <= (1 + SAME_HELD_OUT) * best)
    helps = None if results[0]["mode"] != "none" else chosen["mode"] != "none"
    return {"results": results, "recommended": chosen["mode"], "refining_helps": helps,
            "rule": f"the fewest camera parameters within {SAME_HELD_OUT:.0%} of the best held-out pixel RMS",
            "notes": notes}


def calibrate_image_cell(cell: Cell, *, convention: str = "auto", level: str = "complete",
                         refine_camera: str = "auto", cross_validation: str = "auto", seed: int = 0,
                         progress: Callable[[str, int, float], None] | None = None,
                         cancel: Any = None) -> OneStageRun:
    """One-stage calibration of an image cell (module docstring).

    Args:
        cell: an image cell (measurement.kind "image").
        convention: the kinematic convention ("auto", "dh", "hayati", "cpc", "mcpc", "urdf").
        level: "tool", "base-tool", "offsets-lengths" or "complete".
        refine_camera: "auto", "none", "intrinsics" or "all". "auto" takes the mode cross-validation recommends
            when it runs, else the most the views determine (calib.identify._one_stage.resolve_camera_mode).
        cross_validation: of the camera modes: "auto" (with at least MIN_VIEWS_FOR_CV calibration views),
            "always" or "never".
        seed: seeds the folds.
        progress: called with (stage, iteration, cost): stages "before" and "after".
        cancel: an Event or callable that stops the run.

    Raises:
        MeasurementError: not an image cell, or images of another size than the camera's.
        CalibrationError: no views detected, too few views, and whatever the fits raise.
    """
    camera_file, _, mount = image_cell_setup(cell)
    prior = camera_file.camera
    cal, skipped = image_points_from_cell(cell, "calibration")
    ver, skipped_ver = image_points_from_cell(cell, "verification")
    skipped += skipped_ver
    if len(cal) == 0:
        worst = "; ".join(f"{s['id']}: {s['message']}" for s in skipped[:3])
        raise CalibrationError(f"the board was detected in none of the calibration images ({worst or 'none'}); check "
                               "board.json against the printed board")
    Ts, _ = view_poses(cal, prior)
    # The TOOL placed for the camera (board) frame, so that the convention's TOOL form is regular there.
    T_tool_measured = initial_from_poses(cell.robot_model().fk(None, cal.qs), Ts).T_tool_measured \
        if len(cal) >= 3 else None
    choice = choose_model(cell.robot_model(), convention, T_tool_measured=T_tool_measured)
    model = choice.model
    notes = list(choice.warnings)
    notes += [f"row {s['id']} ({s['split']}) is left out: {s['message']}" for s in skipped]

    def stage(name: str) -> Callable[[int, float], None] | None:
        if progress is None:
            return None
        report = progress
        return lambda k, cost: report(name, k, cost)

    two = two_stage(model, cal, prior, level=level, cancel=cancel)
    two_bt = two if level in ("tool", "base-tool") else two_stage(model, cal, prior, level="base-tool", cancel=cancel)
    cv = None
    if cross_validation == "always" or (cross_validation == "auto" and len(cal) >= MIN_VIEWS_FOR_CV):
        cv = camera_cross_validation(model, cal, prior, two, level=level, rng=np.random.default_rng(seed))
        notes += cv["notes"]
    if refine_camera == "auto" and cv is not None and cv["recommended"] is not None:
        refine_camera = cv["recommended"]
        notes.append(f"refine-camera auto: {refine_camera!r}, which cross-validation recommends ({cv['rule']})")
    after = one_stage(model, cal, prior, start=two.params, W=two.W, level=level, refine_camera=refine_camera,
                      progress=stage("after"), cancel=cancel)
    # The camera held: refined along with BASE and TOOL alone, it would soak up the robot's errors.
    before = one_stage(model, cal, prior, start=two_bt.params, W=two_bt.W, level="base-tool", refine_camera="none",
                       progress=stage("before"), cancel=cancel)
    return OneStageRun(cell.name, mount, choice, cal, ver, two, before, after, cv, skipped, notes)


def _stats(s: ErrorStats) -> dict[str, Any]:
    summary = s.summary()
    keys = ("position_rms_m", "position_max_m", "position_mean_m", "position_std_m", "orientation_rms_rad",
            "orientation_max_rad", "orientation_mean_rad", "orientation_std_rad", "per_axis")
    return {k: summary[k] for k in keys}


def camera_block(fit: OneStage) -> dict[str, Any]:
    """The refined camera in camera.json's shape (K, dist, image_size_px, std), with the mode and the prior."""
    block = camera_json(CameraFile(fit.camera, rms_px=fit.rms_px, method=f"one-stage ({fit.camera_mode})",
                                   std=fit.camera_std))
    block.update(mode=fit.camera_mode, refined=list(fit.camera_free), sigma_px=finite_or_none(fit.sigma_px),
                 prior={"K": fit.prior_camera.K.tolist(), "dist": fit.prior_camera.dist.tolist()})
    return block


def one_stage_to_json(run: OneStageRun, *, cell_path: str | None = None) -> dict[str, Any]:
    """The result JSON: DESIGN.md section 4's keys (poses measured by PnP through the refined camera), the refined
    camera, the image and 3-D verification and the two-stage answer beside it (SI units, pixels)."""
    a, b, two = run.after, run.before, run.two_stage
    model = a.model
    cam = a.camera
    world = a.world_urdf_model()
    params = [{"name": n, "unit": u, "nominal": float(model.nominal[k]), "start": float(a.start[k]),
               "identified": float(a.params[k]), "delta": float(a.params[k] - a.start[k]),
               "std": finite_or_none(a.std[k]), "free": bool(a.selection.free[k])}
              for k, (n, u) in enumerate(zip(model.param_names, model.param_units, strict=True))]
    for p in params:
        if p["name"] in a.selection.removed:
            p["held_because"] = a.selection.removed[p["name"]]
    cal_poses, pose_noise = pose_observations(run.calibration, cam)
    cal_stats = pose_error_stats(cal_poses, a.predict(run.calibration.qs))
    obs = a.observability
    cal_px = image_errors(a, run.calibration, cam)
    out: dict[str, Any] = {
        "format": "robocal-result/1",
        "software": {"robocal": __version__},
        "cell": {"name": run.cell_name, "path": cell_path},
        "method": "one-stage",
        "mount": run.mount,
        "model": model.convention,
        "model_choice": run.choice.as_dict(),
        "subset": a.selection.subset,
        "level": a.selection.subset,
        "converged": True,
        "iterations": a.iterations,
        "convergence": {"reason": a.reason, "evaluations": a.evaluations, "cost_history": a.cost_history,
                        "solve_seconds": a.solve_seconds},
        "observability": {**obs.as_dict(), "cond": finite_or_none(obs.cond), "log_det": finite_or_none(obs.log_det)},
        "parameters": params,
        "held_parameters": a.selection.removed,
        "camera": camera_block(a),
        # The poses' noise (PnP through the refined camera) is what held-out pose errors are judged against.
        "noise": {"pixel_std_px": finite_or_none(a.sigma_px), "position_m": pose_noise.position_m,
                  "orientation_rad": pose_noise.orientation_rad, "given": True},
        "warnings": a.warnings + run.notes,
        "outliers": [],
        "T_world_base": (se3.inverse(a.W) @ model.block_transform(a.params, "base")).tolist(),
        "T_world_base_urdf": world.block_transform(world.nominal, "base").tolist(),
        "calibration": {"n": len(run.calibration), "position_rms_m": cal_stats.summary()["position_rms_m"],
                        "orientation_rms_rad": cal_stats.summary()["orientation_rms_rad"],
                        "rms_px": cal_px["rms_px"], "n_points": run.calibration.n_points,
                        "before": {"rms_px": b.rms_px}},
        "two_stage": {"subset": two.selection.subset, "iterations": two.convergence.iterations,
                      "solve_seconds": two.convergence.solve_seconds,
                      "calibration": {"position_rms_m": two.calibration_rms[0],
                                      "orientation_rms_rad": finite_or_none(two.calibration_rms[1])}},
        "data": {"calibration_ids": list(run.calibration.ids), "verification_ids": list(run.verification.ids),
                 "skipped_rows": run.skipped},
    }
    ver = run.verification
    if len(ver):
        sa, sb = pose_errors(a, ver, cam), pose_errors(b, ver, cam)
        out["verification"] = {"n": len(ver), "before": _stats(sb), "after": _stats(sa),
                               "per_pose": {"before": sb.per_pose(), "after": sa.per_pose()},
                               "measured_with": "PnP through the refined camera"}
        out["image_verification"] = {"before": image_errors(b, ver, b.camera), "after": image_errors(a, ver, cam)}
        out["triangulation"] = {"after": triangulation_errors(a, ver, cam)}
        prior = a.prior_camera
        st = pose_errors(two, ver, prior)
        out["two_stage"]["verification"] = {"n": len(ver), "after": _stats(st),
                                            "measured_with": "PnP through the prior camera"}
        out["two_stage"]["image_verification"] = image_errors(two, ver, prior)
        out["two_stage"]["triangulation"] = triangulation_errors(two, ver, prior)
    else:
        out["verification"] = {"n": 0, "before": None, "after": None}
    if run.camera_cv is not None:
        out["camera_cross_validation"] = run.camera_cv
    return out

