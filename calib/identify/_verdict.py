"""One verdict on an identification result, the same in the workbench, the CLI and the report.

The verdict reads the result JSON (`run_to_json`) and applies its rules in order; the first that
decides names itself in `rule`, says what it found in `headline` and what to do in `next_step`:

1. the fit did not converge, or most rows disagree with it (a wrong model): poor;
2. held-out evidence: the verification rows, or else cross-validation over the calibration rows; with
   neither the result is unverified;
3. the held-out error did not fall below the error before calibration (nominal robot, base and tool
   fitted): poor;
4. an accuracy target set on the cell (cell.json accuracy_target: held-out position RMS, and orientation RMS
   where the cell measures it): pass (good) or fail (poor);
5. cross-validation prefers another fit by more than PREFER_MARGIN, or flags the used one as
   over-fitting: fair, with the recommended fit and its figures;
6. too few held-out rows to judge on their own (fewer than MIN_HELD_OUT and no cross-validation): fair;
   with cross-validation, its held-out error must also be at the noise level (rule 8) for good;
7. outlier rows: fair, until they are checked;
   (a base-tool fit is judged as the registration it is, without this rule);
8. the held-out error against what the measurement noise alone would give (sigma * sqrt(3) for a
   position error norm): within GOOD_RATIO is good, beyond BAD_RATIO is poor, between is fair. When the
   noise is estimated from the residuals, it includes whatever the model leaves unexplained, so the
   comparison only shows that the model generalises: good then also needs the error at most halved by
   calibration (ESTIMATED_NOISE_GAIN); otherwise the data cannot tell noise from unmodelled error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from calib.io import number_or_none

#: Fewer held-out verification rows than this cannot make a good verdict on their own.
MIN_HELD_OUT = 10
#: Held-out RMS within this many times the noise-only RMS is "at the noise level"; beyond BAD_RATIO, poor.
GOOD_RATIO, BAD_RATIO = 1.5, 3.0
#: Cross-validation's recommended fit is preferred when its held-out RMS is this much lower (5 %).
PREFER_MARGIN = 0.05
#: With estimated noise, "good" also needs the held-out error at most this fraction of the error before.
ESTIMATED_NOISE_GAIN = 0.5

LIGHTS = {"good": "green", "fair": "amber", "unverified": "amber", "poor": "red"}


@dataclass(frozen=True)
class Verdict:
    """How good an identification is, in words.

    Attributes:
        level: "good", "fair", "poor" or "unverified".
        rule: the rule that decided, in a few plain words.
        headline: what the numbers say.
        next_step: what to do now ("" when nothing needs doing).
        held_out_position_m: the held-out position RMS judged (verification, else cross-validation).
        before_position_m: the same rows' RMS before calibration, when known.
        floor_position_m: what the measurement noise alone gives, when known.
        evidence: "verification", "cross-validation" or "in-sample".
    """

    level: str
    rule: str
    headline: str
    next_step: str
    held_out_position_m: float | None = None
    before_position_m: float | None = None
    floor_position_m: float | None = None
    evidence: str = "in-sample"

    @property
    def light(self) -> str:
        return LIGHTS[self.level]

    def text(self) -> str:
        """The headline and the next step, as one paragraph."""
        return f"{self.headline} {self.next_step}".strip()

    def as_dict(self) -> dict[str, Any]:
        return {"level": self.level, "light": self.light, "rule": self.rule, "headline": self.headline,
                "next_step": self.next_step, "held_out_position_m": self.held_out_position_m,
                "before_position_m": self.before_position_m, "floor_position_m": self.floor_position_m,
                "evidence": self.evidence}


def _mm(value_m: float | None) -> str:
    return "n/a" if value_m is None else f"{value_m * 1e3:.3f} mm"


def points_per_pose(config: dict[str, Any]) -> int:
    """Known points per row of a points cell (cell.json measurement.points), 1 for other kinds."""
    measurement = config.get("measurement") or {}
    points = measurement.get("points") if measurement.get("kind") == "points" else None
    return len(points) if isinstance(points, list) and points else 1


def accuracy_target(config: dict[str, Any]) -> tuple[float | None, float | None]:
    """The cell's accuracy target (cell.json accuracy_target, validated by the cell loader): the held-out
    position RMS in m and orientation RMS in rad it must reach, None where not set."""
    target = config.get("accuracy_target") or {}
    return number_or_none(target.get("position_m")), number_or_none(target.get("orientation_rad"))


def cell_verdict(result: dict[str, Any], config: dict[str, Any], *, target_position_m: float | None = None,
                 workbench: bool = False) -> Verdict:
    """The verdict on `result` for the cell whose cell.json is `config`: its points per row and its accuracy
    target, which `target_position_m` (robocal identify --target-mm) replaces when given. The CLI, the
    workbench and the report all judge through this, so they agree."""
    position_m, orientation_rad = accuracy_target(config)
    return verdict(result, points_per_pose=points_per_pose(config),
                   target_position_m=position_m if target_position_m is None else target_position_m,
                   target_orientation_rad=orientation_rad, workbench=workbench)


def noise_floor_m(result: dict[str, Any], *, points_per_pose: int = 1) -> float | None:
    """The RMS position error norm the measurement noise alone gives (sigma sqrt(3), isotropic; a points
    row's error is the mean over its k points, so divided by sqrt(k))."""
    sigma = number_or_none((result.get("noise") or {}).get("position_m"))
    if not sigma:
        return None
    return sigma * math.sqrt(3.0) / math.sqrt(max(points_per_pose, 1))


def fit_label(result: dict[str, Any]) -> str:
    """The used fit as cross-validation labels its candidates: "complete" or "complete, prior x1"."""
    prior = result.get("prior") or {}
    strength = number_or_none(prior.get("strength"))
    subset = str(result.get("subset"))
    return subset if strength is None else f"{subset}, prior x{strength:g}"


def _cv_rows(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    cv = result.get("cross_validation") or {}
    rows = {}
    for r in cv.get("results") or []:
        label = r.get("label") or r.get("subset")
        rows[str(label)] = r
    return rows


def _held(row: dict[str, Any] | None) -> float | None:
    return None if row is None else number_or_none((row.get("held_out") or {}).get("position_rms_m"))


def verdict(result: dict[str, Any], *, points_per_pose: int = 1,  # noqa: PLR0911 (one return per rule)
            target_position_m: float | None = None, target_orientation_rad: float | None = None,
            workbench: bool = False) -> Verdict:
    """The verdict on `result` (the identification result JSON).

    Args:
        result: the result JSON.
        points_per_pose: known points per row of a points cell (1 otherwise).
        target_position_m: the accuracy the cell must reach (held-out position RMS), if set.
        target_orientation_rad: the held-out orientation RMS it must also reach, if set; judged only when
            the result has orientation figures (a pose cell) and a position target is set.
        workbench: word the next steps for the workbench (its steps) rather than the command line.
    """
    redo = "identify again (step 5)" if workbench else "run robocal identify again"
    floor = noise_floor_m(result, points_per_pose=points_per_pose)
    noise = result.get("noise") or {}
    estimated = not noise.get("given")
    if not result.get("converged", True):
        reason = (result.get("convergence") or {}).get("reason")
        return Verdict("poor", "the fit did not converge",
                       f"Not usable: the identification did not converge ({reason}).",
                       "Check the data and the parameter subset, then " + redo + ".", floor_position_m=floor)
    flagged = result.get("flagged_rows") or []
    n_cal = int((result.get("calibration") or {}).get("n") or 0)
    if flagged and not result.get("outliers"):  # identify lists no outliers when most rows are flagged
        return Verdict("poor", "most rows disagree with the model",
                       f"{len(flagged)} of {n_cal} calibration rows are outside the noise model: the model, not the "
                       "data, is likely wrong.",
                       "Try a larger parameter subset or another convention, and check the units and joint order.",
                       floor_position_m=floor)

    ver = result.get("verification") or {}
    n_ver = int(ver.get("n") or 0)
    cv_rows = _cv_rows(result)
    used_label = fit_label(result)
    used_cv = cv_rows.get(used_label) or cv_rows.get(str(result.get("subset")))
    if n_ver:
        evidence, n_held = "verification", n_ver
        after = number_or_none((ver.get("after") or {}).get("position_rms_m"))
        after_rad = number_or_none((ver.get("after") or {}).get("orientation_rms_rad"))
        before = number_or_none((ver.get("before") or {}).get("position_rms_m"))
    elif used_cv is not None:
        evidence, n_held = "cross-validation", int((used_cv.get("held_out") or {}).get("n") or 0)
        after = _held(used_cv)
        after_rad = number_or_none((used_cv.get("held_out") or {}).get("orientation_rms_rad"))
        before = _held(cv_rows.get("base-tool"))
    else:
        return Verdict("unverified", "no held-out rows",
                       "Not verified: no verification rows and no cross-validation, so the model was never checked "
                       "on poses it was not fitted to; in-sample residuals flatter it.",
                       "Mark some measured rows as verification (about a quarter), then " + redo + ".",
                       floor_position_m=floor)
    where = f"on {n_held} held-out rows ({evidence})"
    figures = f"{_mm(before)} before, {_mm(after)} after calibration" if before is not None else _mm(after)
    common = {"held_out_position_m": after, "before_position_m": before, "floor_position_m": floor,
              "evidence": evidence}
    if after is None:
        return Verdict("unverified", "no held-out figures", "The result holds no held-out position figures.",
                       redo.capitalize() + ".", **common)
    registration_only = result.get("subset") == "base-tool"  # its "after" is the "before"
    if registration_only:
        figures = f"{_mm(after)} with the nominal robot, base and tool fitted (no kinematic parameter identified)"
    elif before is not None and after >= before:
        return Verdict("poor", "calibration did not reduce the held-out error",
                       f"Calibration did not help: position RMS {where} went from {_mm(before)} to {_mm(after)}.",
                       "Do not deploy this model; use the base-tool fit, check the measurements, or measure more "
                       "and better-spread poses.", **common)
    if target_position_m is not None:
        goal = _mm(target_position_m)
        rotation = ""
        met = after <= target_position_m
        if target_orientation_rad is not None and after_rad is not None:
            goal += f" and {math.degrees(target_orientation_rad):.4g} deg"
            rotation = f"; orientation RMS {math.degrees(after_rad):.4g} deg"
            met = met and after_rad <= target_orientation_rad
        if met:
            return Verdict("good", "the accuracy target is met",
                           f"Pass: meets the {goal} accuracy target: position RMS {where} {figures}{rotation}.",
                           "", **common)
        return Verdict("poor", "the accuracy target is missed",
                       f"Fail: misses the {goal} accuracy target: position RMS {where} {figures}{rotation}.",
                       "Measure more and better-spread poses, or a larger parameter subset if cross-validation "
                       "supports it.", **common)

    cv = result.get("cross_validation") or {}
    rec_label = cv.get("recommended_label") or cv.get("recommended")
    rec_row = cv_rows.get(str(rec_label)) if rec_label else None
    overfits = [f for f in cv.get("overfitting") or [] if str(f).startswith(f"{used_label} (")
                or str(f).startswith(f"{result.get('subset')} (")]
    used_held, rec_held = _held(used_cv), _held(rec_row)
    if rec_row is not None and rec_label != used_label and used_held is not None and rec_held is not None \
            and rec_held < (1 - PREFER_MARGIN) * used_held:
        return Verdict("fair", "cross-validation prefers another fit",
                       f"Position RMS {where}: {figures}. Cross-validation predicts held-out rows better with the "
                       f"{rec_label} fit ({_mm(rec_held)}) than with the {used_label} fit used ({_mm(used_held)})"
                       + (f"; {overfits[0]}" if overfits else "") + ".",
                       f"Use the {rec_label} fit, or measure more poses so that the larger model is supported.",
                       **common)
    if overfits:
        return Verdict("fair", "the fit over-fits", f"Position RMS {where}: {figures}. {overfits[0]}.",
                       "Use a smaller subset or a prior, or measure more poses.", **common)
    if evidence == "verification" and n_ver < MIN_HELD_OUT and used_cv is None:
        return Verdict("fair", "too few held-out rows",
                       f"Position RMS {where}: {figures}; {n_ver} rows are too few to judge on their own.",
                       f"Add verification rows (at least {MIN_HELD_OUT}), or let cross-validation run.", **common)
    outliers = result.get("outliers") or []
    if outliers:
        return Verdict("fair", "outlier rows",
                       f"Position RMS {where}: {figures}; {len(outliers)} calibration row(s) are outliers "
                       f"({', '.join(str(o.get('id')) for o in outliers[:3])}).",
                       "Check those rows (re-measure or exclude them), then " + redo + ".", **common)
    if floor is None:
        return Verdict("fair", "no noise level to compare with", f"Position RMS {where}: {figures}.",
                       "Declare the measurement noise, or set an accuracy target, to judge it.", **common)
    ratio = after / floor
    source = "estimated from the residuals" if estimated else "declared"
    against = f"{ratio:.1f} times the {_mm(floor)} the measurement noise alone gives ({source})"
    if ratio > BAD_RATIO:
        return Verdict("poor", "far above the noise level",
                       f"Position RMS {where}: {figures}, {against}: much of the remaining error is not noise.",
                       "Look for bad rows and unmodelled effects (compliance, thermal drift), or try a larger "
                       "subset.", **common)
    if ratio > GOOD_RATIO:
        return Verdict("fair", "above the noise level",
                       f"Position RMS {where}: {figures}, {against}: some error remains that the model or the noise "
                       "level does not explain.", "Check the worst poses; more and better-spread poses may help.",
                       **common)
    if estimated and (before is None or registration_only or after > ESTIMATED_NOISE_GAIN * before):
        gain = "no kinematic parameter was identified" if registration_only else \
            "calibration removed little of the error"
        return Verdict("fair", "noise estimated, small gain",
                       f"Position RMS {where}: {figures}, {against}. The noise is estimated from the same "
                       f"residuals and {gain}, so these rows cannot tell measurement noise from error the model "
                       "leaves.",
                       "Declare the measurement system's noise or set an accuracy target to judge the result; "
                       "more poses also help.", **common)
    backing = ""
    if evidence == "verification" and n_ver < MIN_HELD_OUT and used_held is not None:
        # a few verification rows are backed by cross-validation over the calibration rows (rule 6)
        if used_held > GOOD_RATIO * floor:
            return Verdict("fair", "too few held-out rows",
                           f"Position RMS {where}: {figures}, {against}; but cross-validation over the calibration "
                           f"rows predicts {_mm(used_held)} on new poses, and {n_ver} rows are too few to settle it.",
                           f"Add verification rows (at least {MIN_HELD_OUT}).", **common)
        backing = f" Only {n_ver} verification rows: cross-validation over the calibration rows agrees " \
                  f"({_mm(used_held)} held out)."
    return Verdict("good", "at the noise level",
                   f"Good calibration: position RMS {where}: {figures}, {against}.{backing}", "", **common)
