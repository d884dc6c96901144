"""Forward verification on held-out rows, cross-validation, subset comparison (book section 13.2, Q7).

Errors are measured minus predicted in the measurement (world) frame: position components x, y, z
and the ZYX Euler angles (alpha about z, beta about y, gamma about x) of R_measured R_predicted^T, as
Tables 13.4.4/13.4.5 report them, plus the norms of the position and rotation-vector errors.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.errors import CalibrationError
from calib.identify._observations import Observations, require
from calib.identify._solve import Identification, identify
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]
AXES = ("x", "y", "z", "alpha", "beta", "gamma")


@dataclass(frozen=True)
class ErrorStats:
    """Pose errors of a set of rows.

    Attributes:
        ids: row ids.
        position: (N, 3) position errors, m, world axes.
        rotation: (N, 3) rotation-vector errors, rad (empty for position-only rows).
        euler_zyx: (N, 3) ZYX angles (alpha, beta, gamma) of the rotation errors, rad.
    """

    ids: tuple[str, ...]
    position: Array
    rotation: Array
    euler_zyx: Array

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def position_norms(self) -> Array:
        return np.linalg.norm(self.position, axis=1)

    @property
    def rotation_norms(self) -> Array:
        return np.linalg.norm(self.rotation, axis=1) if self.rotation.size else np.zeros(0)

    def summary(self) -> dict[str, Any]:
        """The DESIGN.md keys (position_rms_m, position_max_m, orientation_rms_rad, orientation_max_rad) and more."""
        pn, rn = self.position_norms, self.rotation_norms
        out: dict[str, Any] = {
            "n": self.n,
            "position_rms_m": float(np.sqrt(np.mean(pn**2))), "position_max_m": float(pn.max()),
            "position_mean_m": float(pn.mean()), "position_std_m": float(pn.std(ddof=1)) if self.n > 1 else 0.0,
        }
        if rn.size:
            out.update(orientation_rms_rad=float(np.sqrt(np.mean(rn**2))), orientation_max_rad=float(rn.max()),
                       orientation_mean_rad=float(rn.mean()),
                       orientation_std_rad=float(rn.std(ddof=1)) if self.n > 1 else 0.0)
        else:
            out.update(orientation_rms_rad=None, orientation_max_rad=None, orientation_mean_rad=None,
                       orientation_std_rad=None)
        out["per_axis"] = self.per_axis()
        return out

    def per_axis(self) -> dict[str, dict[str, float]]:
        """Mean |e|, max |e|, RMS and std per axis (Tables 13.4.4 / 13.4.5 report mean and max)."""
        cols = [self.position[:, k] for k in range(3)]
        if self.euler_zyx.size:
            cols += [self.euler_zyx[:, k] for k in range(3)]
        out = {}
        for name, c in zip(AXES, cols, strict=False):
            out[name] = {"mean_abs": float(np.mean(np.abs(c))), "max_abs": float(np.max(np.abs(c))),
                         "rms": float(np.sqrt(np.mean(c * c))), "std": float(c.std(ddof=1)) if c.size > 1 else 0.0}
        return out

    def per_pose(self) -> list[dict[str, Any]]:
        pn, rn = self.position_norms, self.rotation_norms
        rows = []
        for i, rid in enumerate(self.ids):
            row: dict[str, Any] = {"id": rid, "position_m": float(pn[i]),
                                   "dx_m": float(self.position[i, 0]), "dy_m": float(self.position[i, 1]),
                                   "dz_m": float(self.position[i, 2])}
            if rn.size:
                row["orientation_rad"] = float(rn[i])
            rows.append(row)
        return rows


def pose_error_stats(obs: Observations, T_pred: npt.ArrayLike) -> ErrorStats:
    """Errors measured minus predicted for `obs` given predicted poses T_pred (N, 4, 4), same frame."""
    T_pred = np.asarray(T_pred, dtype=np.float64)
    if obs.kind == "pose":
        e = se3.pose_error(np.asarray(obs.T_meas), T_pred)
        R_err = np.asarray(obs.T_meas)[:, :3, :3] @ np.swapaxes(T_pred[:, :3, :3], -1, -2)
        return ErrorStats(obs.ids, e[:, :3], e[:, 3:], se3.zyx_euler_from_matrix(R_err))
    if obs.kind == "position":
        return ErrorStats(obs.ids, np.asarray(obs.p_meas) - T_pred[:, :3, 3], np.zeros((0, 3)), np.zeros((0, 3)))
    pts = np.einsum("nij,kj->nki", T_pred[:, :3, :3], require(obs.points_tool, "points_tool")) + T_pred[:, None, :3, 3]
    d = (np.asarray(obs.points_meas) - pts).mean(axis=1)
    return ErrorStats(obs.ids, d, np.zeros((0, 3)), np.zeros((0, 3)))


def verify(ident: Identification, obs: Observations) -> ErrorStats:
    """Forward verification: the identified model's predictions against rows it never saw."""
    overlap = set(ident.calibration_ids) & set(obs.ids)
    if overlap:
        raise CalibrationError(f"verification rows {sorted(overlap)[:5]} were used for calibration; verify on "
                               "rows the fit never saw")
    return pose_error_stats(obs, ident.predict(obs.qs))


@dataclass(frozen=True)
class CrossValidation:
    """Held-out errors of one parameter subset.

    Attributes:
        subset: the subset.
        folds: number of folds (= rows for leave-one-out).
        held_out: the pooled held-out errors of every row (each predicted by the fit without it).
        in_sample_position_rms_m, in_sample_orientation_rms_rad: of the fit on all rows.
        n_parameters: parameters identified on all rows.
        failed_folds: folds whose fit failed (too few rows for the subset, say), with the reason.
    """

    subset: str
    folds: int
    held_out: ErrorStats
    in_sample_position_rms_m: float
    in_sample_orientation_rms_rad: float
    n_parameters: int
    failed_folds: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        s = self.held_out.summary()
        return {"subset": self.subset, "folds": self.folds, "n_parameters": self.n_parameters,
                "held_out": {k: s[k] for k in ("n", "position_rms_m", "position_max_m", "orientation_rms_rad",
                                               "orientation_max_rad")},
                "in_sample": {"position_rms_m": self.in_sample_position_rms_m,
                              "orientation_rms_rad": self.in_sample_orientation_rms_rad},
                "failed_folds": self.failed_folds}


def fold_indices(n: int, folds: int | None, rng: np.random.Generator) -> list[npt.NDArray[np.intp]]:
    """Held-out index sets: leave-one-out when `folds` is None or >= n, else k seeded random folds."""
    if folds is None or folds >= n:
        return [np.array([i]) for i in range(n)]
    if folds < 2:
        raise CalibrationError("cross-validation needs at least 2 folds")
    perm = rng.permutation(n)
    return [np.sort(perm[k::folds]) for k in range(folds)]


def cross_validate(model: KinematicModel, obs: Observations, *, subset: str | Sequence[str], rng: np.random.Generator,
                   folds: int | None = None, progress: Callable[[int, int], None] | None = None,
                   **identify_kwargs: Any) -> CrossValidation:
    """k-fold (or leave-one-out) cross-validation of one subset: each row predicted by a fit without it."""
    full = identify(model, obs, subset=subset, **identify_kwargs)
    sets = fold_indices(len(obs), folds, rng)
    position = np.full((len(obs), 3), np.nan)
    rotation = np.full((len(obs), 3), np.nan) if obs.kind == "pose" else np.zeros((0, 3))
    euler = np.full((len(obs), 3), np.nan) if obs.kind == "pose" else np.zeros((0, 3))
    failed = []
    for k, held in enumerate(sets):
        train = np.setdiff1d(np.arange(len(obs)), held)
        try:
            fit = identify(model, obs.subset(train), subset=subset, **identify_kwargs)
        except CalibrationError as exc:
            failed.append(f"fold {k + 1}: {exc}")
            continue
        stats = verify(fit, obs.subset(held))
        position[held] = stats.position
        if obs.kind == "pose":
            rotation[held] = stats.rotation
            euler[held] = stats.euler_zyx
        if progress is not None:
            progress(k + 1, len(sets))
    ok = ~np.isnan(position[:, 0])
    if not ok.any():
        raise CalibrationError(f"cross-validation of subset {subset!r} failed in every fold: {failed[0]}")
    held_out = ErrorStats(tuple(np.asarray(obs.ids)[ok]), position[ok], rotation[ok] if rotation.size else rotation,
                          euler[ok] if euler.size else euler)
    return CrossValidation(subset=full.selection.subset, folds=len(sets), held_out=held_out,
                           in_sample_position_rms_m=full.calibration_rms[0],
                           in_sample_orientation_rms_rad=full.calibration_rms[1],
                           n_parameters=full.selection.n_free, failed_folds=failed)


def recommend_subset(results: Sequence[CrossValidation]) -> dict[str, Any]:
    """The subset with the lowest held-out position RMS (orientation breaks near-ties), and over-fitting
    flags: a subset with more parameters that fits better in-sample but worse held-out than a smaller one."""
    if not results:
        raise CalibrationError("no cross-validation results to compare")

    def key(r: CrossValidation) -> tuple[float, float]:
        s = r.held_out.summary()
        return (round(s["position_rms_m"], 9), s["orientation_rms_rad"] or 0.0)

    best = min(results, key=key)
    flags = []
    for big in results:
        for small in results:
            if big.n_parameters <= small.n_parameters:
                continue
            b, s = big.held_out.summary(), small.held_out.summary()
            if big.in_sample_position_rms_m < small.in_sample_position_rms_m and \
                    b["position_rms_m"] > s["position_rms_m"]:
                flags.append(f"{big.subset} ({big.n_parameters} parameters) over-fits: it fits the calibration "
                             f"rows better than {small.subset} ({big.in_sample_position_rms_m * 1e3:.3f} vs "
                             f"{small.in_sample_position_rms_m * 1e3:.3f} mm) but predicts held-out rows worse "
                             f"({b['position_rms_m'] * 1e3:.3f} vs {s['position_rms_m'] * 1e3:.3f} mm)")
    return {"recommended": best.subset, "overfitting": flags,
            "reason": f"lowest held-out position RMS ({best.held_out.summary()['position_rms_m'] * 1e3:.3f} mm)"}


def error_versus_pose_count(model: KinematicModel, calibration: Observations, verification: Observations, *,
                            counts: Sequence[int], repeats: int, rng: np.random.Generator,
                            subset: str | Sequence[str] = "complete", **identify_kwargs: Any) -> list[dict[str, Any]]:
    """Verification error against the number of calibration poses (the study of book Fig. 13.3.2).

    For each count, `repeats` random subsets of the calibration rows are fitted and verified.
    Returns rows {n_poses, position_mean_m, position_std_m, orientation_mean_rad, orientation_std_rad, failed}.
    """
    out = []
    for m in counts:
        if m > len(calibration):
            raise CalibrationError(f"{m} poses asked for but only {len(calibration)} calibration rows exist")
        pos, rot, failed = [], [], 0
        for _ in range(repeats):
            rows = np.sort(rng.choice(len(calibration), size=m, replace=False))
            try:
                fit = identify(model, calibration.subset(rows), subset=subset, **identify_kwargs)
            except CalibrationError:
                failed += 1
                continue
            s = verify(fit, verification).summary()
            pos.append(s["position_mean_m"])
            rot.append(s["orientation_mean_rad"] if s["orientation_mean_rad"] is not None else np.nan)
        out.append({"n_poses": int(m), "position_mean_m": float(np.mean(pos)) if pos else None,
                    "position_std_m": float(np.std(pos)) if pos else None,
                    "orientation_mean_rad": float(np.mean(rot)) if rot else None,
                    "orientation_std_rad": float(np.std(rot)) if rot else None, "failed": failed})
    return out
