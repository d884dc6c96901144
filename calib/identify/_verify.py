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

from calib.errors import CalibrationError
from calib.identify._error_stats import ErrorStats, pose_error_stats
from calib.identify._observations import MeasurementNoise, Observations
from calib.identify._prior import Prior
from calib.identify._solve import Identification, identify
from calib.models import KinematicModel

Array = npt.NDArray[np.float64]


def verify(ident: Identification, obs: Observations) -> ErrorStats:
    """Forward verification: the identified model's predictions against rows it never saw."""
    overlap = set(ident.calibration_ids) & set(obs.ids)
    if overlap:
        raise CalibrationError(f"verification rows {sorted(overlap)[:5]} were used for calibration; verify on "
                               "rows the fit never saw")
    return pose_error_stats(obs, ident.predict(obs.qs))


@dataclass(frozen=True)
class CrossValidation:
    """Held-out errors of one candidate fit: a parameter subset, with or without a prior.

    Attributes:
        subset: the subset.
        folds: number of folds (= rows for leave-one-out).
        held_out: the pooled held-out errors of every row (each predicted by the fit without it).
        in_sample_position_rms_m, in_sample_orientation_rms_rad: of the fit on all rows.
        n_parameters: parameters identified on all rows.
        failed_folds: folds whose fit failed (too few rows for the subset, say), with the reason.
        prior: the prior on deviations from nominal, or None.
        noise: the noise of the fit on all rows (estimated there, or declared); each fold estimates its
            own from its training rows.
    """

    subset: str
    folds: int
    held_out: ErrorStats
    in_sample_position_rms_m: float
    in_sample_orientation_rms_rad: float
    n_parameters: int
    failed_folds: list[str] = field(default_factory=list)
    prior: Prior | None = None
    noise: MeasurementNoise | None = None

    @property
    def prior_strength(self) -> float | None:
        return None if self.prior is None else self.prior.strength

    @property
    def label(self) -> str:
        """The candidate in words: "complete" or "complete, prior x1"."""
        return self.subset if self.prior is None else f"{self.subset}, {self.prior.label()}"

    def as_dict(self) -> dict[str, Any]:
        s = self.held_out.summary()
        noise = None if self.noise is None else {"position_m": self.noise.position_m,
                                                 "orientation_rad": self.noise.orientation_rad,
                                                 "given": self.noise.given}
        return {"subset": self.subset, "prior_strength": self.prior_strength, "label": self.label,
                "folds": self.folds, "n_parameters": self.n_parameters, "noise": noise,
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
    """k-fold (or leave-one-out) cross-validation of one subset: each row predicted by a fit without it.

    Noise that is not declared is estimated in each fold from its training rows alone (the held-out rows
    never inform their own prediction); the estimate on all rows only starts each fold's iteration,
    which converges to the same fixed point from any start.
    """
    full = identify(model, obs, subset=subset, **identify_kwargs)
    noise = identify_kwargs.get("noise")
    if noise is None or not noise.given:
        identify_kwargs = {**identify_kwargs, "noise": MeasurementNoise(full.noise.position_m,
                                                                         full.noise.orientation_rad, given=False)}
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
                           n_parameters=full.selection.n_free, failed_folds=failed, prior=full.prior,
                           noise=full.noise)


def recommend_subset(results: Sequence[CrossValidation]) -> dict[str, Any]:
    """The candidate (subset and prior) with the lowest held-out position RMS (orientation breaks near-ties),
    over-fitting flags (a subset with more parameters that fits better in-sample but worse held-out than a
    smaller one, both without a prior), and a closing note with every candidate's held-out figures."""
    if not results:
        raise CalibrationError("no cross-validation results to compare")

    def key(r: CrossValidation) -> tuple[float, float]:
        s = r.held_out.summary()
        return (round(s["position_rms_m"], 9), s["orientation_rms_rad"] or 0.0)

    best = min(results, key=key)
    flags = []
    plain = [r for r in results if r.prior is None]
    for big in plain:
        for small in plain:
            if big.n_parameters <= small.n_parameters:
                continue
            b, s = big.held_out.summary(), small.held_out.summary()
            if big.in_sample_position_rms_m < small.in_sample_position_rms_m and \
                    b["position_rms_m"] > s["position_rms_m"]:
                flags.append(f"{big.subset} ({big.n_parameters} parameters) over-fits: it fits the calibration "
                             f"rows better than {small.subset} ({big.in_sample_position_rms_m * 1e3:.3f} vs "
                             f"{small.in_sample_position_rms_m * 1e3:.3f} mm) but predicts held-out rows worse "
                             f"({b['position_rms_m'] * 1e3:.3f} vs {s['position_rms_m'] * 1e3:.3f} mm)")
    kind = "leave-one-out" if best.folds == best.held_out.n else f"{best.folds}-fold"
    figures = "; ".join(f"{r.label} {_figures(r)}" for r in results)
    why = f"lowest held-out position RMS ({_figures(best)}, {kind})"
    if best.prior is not None:
        why += (f"; the prior at {best.prior.strength:g} times the manufacturing tolerances keeps the poorly "
                "determined parameters near nominal")
    return {"recommended": best.subset, "recommended_prior_strength": best.prior_strength,
            "recommended_label": best.label, "overfitting": flags, "reason": why,
            "note": f"held-out ({kind}, pooled RMS over {best.held_out.n} rows): {figures}"}


def _figures(r: CrossValidation) -> str:
    s = r.held_out.summary()
    o = s["orientation_rms_rad"]
    return f"{s['position_rms_m'] * 1e3:.3f} mm" + ("" if o is None else f" / {np.rad2deg(o):.3f} deg")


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
