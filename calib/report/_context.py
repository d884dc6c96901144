"""The report's content, section by section (book notes ch. 12-13, section 6), as plain data for the
template: numbers stay SI here and are formatted to mm and degrees by the template's filters.

Nothing here flatters a result: the verdict compares the held-out verification error with the error
the measurement noise alone would give, and a simulated cell's truth.json is mentioned, never used.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from calib.identify import cell_verdict, fit_label, noise_floor_m, points_per_pose
from calib.report import _plots
from calib.report._format import MISSING, deg, get_key, mm, number_or_none, sig
from calib.report._inputs import ReportInputs, result_mismatches

#: |r| above which two identified parameters are listed as strongly correlated (as calib.identify warns).
CORRELATION_LIMIT = 0.9
#: A parameter change this large is flagged: it often means a rough base/tool was absorbed (notes 6.8).
LARGE_DELTA = {"m": 5e-3, "rad": math.radians(1.0), "1": math.radians(1.0)}
#: Per-pose tables longer than this show only the worst poses.
MAX_POSE_ROWS = 40

AXIS_LABELS = {"x": ("x", "m"), "y": ("y", "m"), "z": ("z", "m"),
               "alpha": ("\u03b1 (about z)", "rad"), "beta": ("\u03b2 (about y)", "rad"),
               "gamma": ("\u03b3 (about x)", "rad")}




# --------------------------------------------------------------------------------------------------
# Cell and model.


def _robot_title(inputs: ReportInputs) -> str:
    key = get_key(inputs.cell.truth, "robot")
    if isinstance(key, str):
        from calib.models.robots import ROBOTS

        entry = ROBOTS.get(key)
        if entry is not None:
            return f"{entry.title} ({entry.source})"
        return key
    text = inputs.cell.robot_text or ""
    import re

    m = re.search(r"<robot\s[^>]*name\s*=\s*[\"']([^\"']*)[\"']", text)
    return m.group(1) if m and m.group(1) else "(unnamed robot)"


def cell_section(inputs: ReportInputs) -> dict[str, Any]:
    cell, result = inputs.cell, inputs.result
    model = cell.robot_model()
    kinds = cell.resolved_joint_kinds()
    n_joints = len(kinds)
    n_prismatic = sum(1 for k in kinds if k == "prismatic")
    cal = cell.indices("calibration")
    joints = []
    for j, (name, kind) in enumerate(zip(cell.joint_names, kinds, strict=True)):
        unit = "m" if kind == "prismatic" else "rad"
        covered = cell.q[cal, j] if len(cal) else np.zeros(0)
        lo, hi = (float(v) for v in cell.joint_limits[j])
        entry = {"name": name, "kind": kind, "unit": unit, "lower": lo, "upper": hi,
                 "covered_min": float(covered.min()) if covered.size else None,
                 "covered_max": float(covered.max()) if covered.size else None}
        span = hi - lo
        entry["coverage"] = ((entry["covered_max"] - entry["covered_min"]) / span
                             if covered.size and math.isfinite(span) and span > 0 else None)
        joints.append(entry)
    noise = result.get("noise") or {}
    length_unit, angle_unit = cell.length_unit, cell.angle_unit
    camera = None
    if cell.camera is not None:
        camera = [(k, _short(v)) for k, v in cell.camera.items()]
    return {
        "name": cell.name, "path": str(inputs.cell_dir), "robot_title": _robot_title(inputs),
        "robot": dict(cell.robot), "nominal_convention": model.convention, "model": result.get("model"),
        "subset": result.get("subset"), "loss": result.get("loss"), "n_joints": n_joints,
        "n_prismatic": n_prismatic, "joint_string": "".join("P" if k == "prismatic" else "R" for k in kinds),
        "bound": model.complete_count(), "joints": joints, "kind": cell.kind,
        "csv_units": f"{length_unit}, {angle_unit}", "noise_position_m": number_or_none(noise.get("position_m")),
        "noise_orientation_rad": number_or_none(noise.get("orientation_rad")), "noise_given": bool(noise.get("given")),
        "noise_note": get_key(cell.config, "measurement", "noise", "note"),
        "simulated": cell.truth is not None, "camera": camera,
        "initial": {"method": get_key(result, "initial_base_tool", "method"),
                    "position_rms_m": number_or_none(get_key(result, "initial_base_tool", "position_rms_m"))},
        "n_points": points_per_pose(inputs.cell.config),
        "operator": cell.config.get("operator"), "world_frame": get_key(cell.config, "measurement", "world_frame"),
    }


def _short(v: Any, limit: int = 120) -> str:
    text = v if isinstance(v, str) else repr(v)
    return text if len(text) <= limit else text[: limit - 1] + "\u2026"


# --------------------------------------------------------------------------------------------------
# Identifiability and identification.


def identifiability_section(result: dict[str, Any]) -> dict[str, Any]:
    obs = result["observability"]
    params = result["parameters"]
    held = dict(result.get("held_parameters") or {})
    held.update({p["name"]: p["held_because"] for p in params if p.get("held_because") and p["name"] not in held})
    order = {p.get("name"): k for k, p in enumerate(params)}
    n_free = sum(1 for p in params if p.get("free", p.get("std") is not None))
    rank, n_par = obs.get("rank"), obs.get("n_parameters", n_free)
    sv = obs.get("singular_values") or []
    return {
        "rank": rank, "n_parameters": n_par, "n_equations": obs.get("n_equations"), "cond": obs.get("cond"),
        "measures": [(k, obs.get(k)) for k in ("O1", "O2", "O3", "O4", "O5") if k in obs],
        "log_det": obs.get("log_det"), "scaling": obs.get("scaling", "unit"),
        "full_rank": rank is not None and n_par is not None and rank >= n_par,
        "unobservable": list(obs.get("unobservable") or []),
        "held": sorted(held.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])),
        "n_model_parameters": len(params), "n_free": n_free,
        "smallest_sv": min(sv) if sv else None, "largest_sv": max(sv) if sv else None,
        "spectrum_plot": _plots.spectrum_figure(sv, scaling=obs.get("scaling", "unit"), rank=rank),
    }


def identification_section(result: dict[str, Any]) -> dict[str, Any]:
    conv = result.get("convergence") or {}
    history = conv.get("cost_history") or []
    rows = []
    large = []
    for p in result["parameters"]:
        unit = str(p.get("unit", ""))
        delta = number_or_none(p.get("delta"))
        free = bool(p.get("free", p.get("std") is not None))  # results without "free": identified ones have a std
        is_large = free and delta is not None and abs(delta) > LARGE_DELTA.get(unit, math.inf)
        rows.append({"name": str(p.get("name", "?")), "unit": unit, "nominal": p.get("nominal"),
                     "start": p.get("start"), "identified": p.get("identified"), "delta": delta, "std": p.get("std"),
                     "free": free, "large": is_large})
        if is_large:
            large.append(p["name"])
    corr = result.get("correlation") or {}
    names, matrix = list(corr.get("names") or []), corr.get("matrix") or []
    pairs = []
    if names and len(matrix) == len(names):
        z = np.array(matrix, dtype=np.float64)
        iu = np.triu_indices(len(names), k=1)
        for a, b in zip(*iu, strict=True):
            if np.isfinite(z[a, b]) and abs(z[a, b]) > CORRELATION_LIMIT:
                pairs.append((names[a], names[b], float(z[a, b])))
        pairs.sort(key=lambda t: -abs(t[2]))
    return {
        "method": conv.get("method"), "reason": str(conv.get("reason") or "no reason recorded").rstrip("."),
        "evaluations": conv.get("evaluations"),
        "converged": result.get("converged"), "iterations": result.get("iterations"), "loss": result.get("loss"),
        "final_cost": history[-1] if history else None, "variance_factor": result.get("variance_factor"),
        "cost_plot": _plots.cost_figure(history), "parameters": rows, "large_deltas": large,
        "correlated": pairs, "correlation_limit": CORRELATION_LIMIT,
        "correlation_plot": _plots.correlation_figure(names, matrix),
        "warnings": list(result.get("warnings") or []),
    }


# --------------------------------------------------------------------------------------------------
# Data, verification, cross-validation.


#: The columns of the report's table of excluded and reweighted rows (the result's data.weighted_rows).
WEIGHTED_ROW_KEYS = ("id", "split", "weight", "position_m", "orientation_rad", "residual_when_excluded_m")


def data_section(inputs: ReportInputs) -> dict[str, Any]:
    cell, result = inputs.cell, inputs.result
    counts = cell.split_counts()
    weights = cell.weights
    measured = cell.measured
    non_unit = int(np.sum(measured & (weights != 1.0)))
    zero = int(np.sum(measured & (weights == 0.0)))
    cal = result.get("calibration") or {}
    ver = result.get("verification") or {}
    weighted = get_key(result, "data", "weighted_rows")
    return {
        "weighted_rows": [{k: r.get(k) for k in WEIGHTED_ROW_KEYS} for r in weighted if isinstance(r, dict)]
        if isinstance(weighted, list) else [],
        "counts": counts, "total": len(cell), "kind": cell.kind,
        "outliers": [{"id": o.get("id"), "chi2": o.get("chi2"), "threshold": o.get("threshold")}
                     for o in result.get("outliers") or [] if isinstance(o, dict)],
        "non_unit_weights": non_unit, "zero_weights": zero, "calibration_n": cal.get("n"),
        "verification_n": ver.get("n", 0),
        "calibration_rms": {"after": (cal.get("position_rms_m"), cal.get("orientation_rms_rad")),
                            "before": (get_key(cal, "before", "position_rms_m"),
                                       get_key(cal, "before", "orientation_rms_rad"))},
    }


def _norm_rows(stats: dict[str, Any] | None) -> dict[str, Any]:
    s = stats or {}
    return {"position": [s.get(f"position_{k}_m") for k in ("mean", "std", "rms", "max")],
            "orientation": [s.get(f"orientation_{k}_rad") for k in ("mean", "std", "rms", "max")]}


def verification_section(result: dict[str, Any]) -> dict[str, Any]:
    v = result.get("verification") or {}
    n = int(v.get("n") or 0)
    if not n:
        return {"n": 0}
    before, after = v.get("before") or {}, v.get("after") or {}
    axes = []
    for key, (label, unit) in AXIS_LABELS.items():
        b, a = get_key(before, "per_axis", key), get_key(after, "per_axis", key)
        if a is None and b is None:
            continue
        axes.append({"label": label, "unit": unit,
                     "before": [get_key(b, k) for k in ("mean_abs", "max_abs", "rms", "std")],
                     "after": [get_key(a, k) for k in ("mean_abs", "max_abs", "rms", "std")]})
    per_pose = v.get("per_pose") or {}
    pb, pa = list(per_pose.get("before") or []), list(per_pose.get("after") or [])
    by_id = {str(r.get("id")): r for r in pb}
    pose_rows = [{"id": str(r.get("id")), "after": r, "before": by_id.get(str(r.get("id")), {})} for r in pa]
    shown = pose_rows
    if len(pose_rows) > MAX_POSE_ROWS:
        shown = sorted(pose_rows, key=lambda r: -(r["after"].get("position_m") or 0.0))[:MAX_POSE_ROWS]
    has_orientation = after.get("orientation_rms_rad") is not None
    return {
        "n": n, "before": before, "after": after, "norms_before": _norm_rows(before),
        "norms_after": _norm_rows(after), "axes": axes, "has_orientation": has_orientation,
        "pose_rows": shown, "pose_rows_total": len(pose_rows), "pose_rows_truncated": len(shown) < len(pose_rows),
        "per_pose_plot": _plots.per_pose_figure(pb, pa, _plots.excluded_verification_rows(result)),
        "histogram_plot": _plots.histogram_figure(pb, pa),
        "pose_study_plot": _plots.pose_study_figure(result.get("pose_study") or []),
    }


def cross_validation_section(result: dict[str, Any]) -> dict[str, Any] | None:
    cv = result.get("cross_validation")
    if not isinstance(cv, dict) or not cv.get("results"):
        return None
    rows = [{"subset": r.get("subset"), "n_parameters": r.get("n_parameters"), "folds": r.get("folds"),
             "held_out": {k: get_key(r, "held_out", k)
                          for k in ("position_rms_m", "position_max_m", "orientation_rms_rad")},
             "in_sample": {"position_rms_m": get_key(r, "in_sample", "position_rms_m")},
             "failed_folds": list(r.get("failed_folds") or [])} for r in cv["results"] if isinstance(r, dict)]
    return {"results": rows, "recommended": cv.get("recommended"), "reason": cv.get("reason"),
            "overfitting": list(cv.get("overfitting") or []), "used": result.get("subset")}


# --------------------------------------------------------------------------------------------------
# Configuration selection (selection.json, every key optional).

#: The selection methods and measures of calib.select in words (the report names the code beside them).
SELECTION_METHOD_WORDS = {"sa": "simulated annealing", "pairwise": "pairwise exchange (variant 1)",
                          "pairwise-systematic": "pairwise exchange (variant 2)", "detmax": "DETMAX",
                          "random": "random search", "exhaustive": "exhaustive search"}
SELECTION_MEASURE_WORDS = {"cond": "condition number", "O1": "O1 (Borm & Menq)", "O2": "O2 (inverse condition number)",
                           "O3": "O3 (smallest singular value)", "O4": "O4 (noise amplification index)",
                           "O5": "O5 (Sun & Hollerbach)", "D": "D-optimality (log det)"}
#: Keys shown in their own tables or sentences; any other key is listed under "further recorded values".
_SELECTION_KNOWN = {"method", "measure", "settings", "chosen", "chosen_ids", "selected", "ids", "trace", "before",
                    "after", "measure_before", "measure_after", "format", "seed", "pool", "filters",
                    "held_parameters", "parameters", "stop_reason", "iterations", "evaluations", "seconds",
                    "cancelled", "trace_note", "cell", "software", "verification_ids"}


def _trace_columns(trace: Any) -> dict[str, list[Any]]:
    """A trace given as {column: [values]} or as [{column: value}, ...], as columns."""
    if isinstance(trace, dict):
        return {str(k): list(v) for k, v in trace.items() if isinstance(v, list)}
    if isinstance(trace, list) and trace and all(isinstance(r, dict) for r in trace):
        keys = list(dict.fromkeys(k for r in trace for k in r))
        return {str(k): [r.get(k) for r in trace] for k in keys}
    return {}


def _value_text(v: Any) -> str:
    """A recorded value as a figure or words: numbers with 6 significant digits, None as "not set",
    lists of names joined (or counted when long), nested tables as "key value" pairs."""
    if v is None or isinstance(v, bool):
        return {None: "not set", True: "yes", False: "no"}[v]
    if isinstance(v, float):
        return sig(v, 6)
    if isinstance(v, list):
        short = len(v) <= 8 and all(isinstance(x, str | int) for x in v)
        return ", ".join(str(x) for x in v) if short and v else "none" if not v else f"{len(v)} values"
    if isinstance(v, dict):
        return _short("; ".join(f"{k} {_value_text(x)}" for k, x in v.items()), 200)
    return _short(v)


def _flat_rows(obj: Any, prefix: str = "") -> list[tuple[str, str]]:
    """A table of (name, value) rows of a recorded dict, one level of nesting spelled "outer: inner"."""
    if not isinstance(obj, dict):
        return [] if obj is None else [(prefix or "value", _value_text(obj))]
    rows = []
    for k, v in obj.items():
        name = f"{prefix}: {k}" if prefix else str(k)
        rows.extend(_flat_rows(v, name) if isinstance(v, dict) and not prefix else [(name, _value_text(v))])
    return rows


def _measure_table(sel: dict[str, Any], measure: str) -> list[dict[str, Any]]:
    """Rows (measure, random set, chosen set) of every measure recorded before and after the selection
    (selection.json's `before`/`after` as {value, measures} or plain numbers)."""
    def measures(key: str, old_key: str) -> dict[str, Any]:
        value = sel.get(key, sel.get(old_key))
        if isinstance(value, dict):
            found = {k: v for k, v in (value.get("measures") or {}).items() if k in SELECTION_MEASURE_WORDS}
            return found or ({measure: value["value"]} if "value" in value else {})
        return {} if value is None else {measure: value}

    before, after = measures("before", "measure_before"), measures("after", "measure_after")
    names = [measure, *[k for k in dict.fromkeys([*before, *after]) if k != measure]]
    return [{"measure": SELECTION_MEASURE_WORDS.get(k, k), "code": k, "chosen": k == measure,
             "before": _value_text(before.get(k)) if k in before else MISSING,
             "after": _value_text(after.get(k)) if k in after else MISSING,
             "better": "lower" if k == "cond" else "higher"} for k in names if k in before or k in after]


def held_groups(held: Any) -> list[dict[str, Any]]:
    """Held parameters grouped by their reason: [{reason, names}], the most common reason first; reasons
    that differ only in the joint they name ("joint 3's axis") are one group."""
    groups: dict[str, list[str]] = {}
    for name, reason in (held.items() if isinstance(held, dict) else []):
        groups.setdefault(re.sub(r"joint \d+'s", "the next joint's", str(reason)), []).append(str(name))
    return [{"reason": r, "names": n} for r, n in sorted(groups.items(), key=lambda g: -len(g[1]))]


def selection_section(inputs: ReportInputs) -> dict[str, Any] | None:
    sel = inputs.selection
    if sel is None:
        return None
    measure = str(sel.get("measure") or "measure")
    method = sel.get("method")
    chosen = next((sel[k] for k in ("chosen", "chosen_ids", "selected", "ids") if isinstance(sel.get(k), list)), None)
    chosen_ids = [str(c) for c in chosen] if chosen is not None else []
    ids = set(inputs.cell.ids)
    cal_ids = {inputs.cell.ids[i] for i in inputs.cell.indices("calibration")}
    before = sel.get("before")
    random_ids = [str(i) for i in before.get("ids") or []] if isinstance(before, dict) else []
    filters = [{"name": str(f.get("name")), "before": f.get("before"), "removed": f.get("removed"),
                "kept": f.get("kept"), "reasons": "; ".join(f"{r}: {n}" for r, n in (f.get("reasons") or {}).items()),
                "note": str(f.get("note") or "")} for f in sel.get("filters") or [] if isinstance(f, dict)]
    pool = sel.get("pool") if isinstance(sel.get("pool"), dict) else {}
    search = [(label, _value_text(sel[k])) for k, label in (("iterations", "iterations"),
              ("evaluations", "evaluations of the measure"), ("seed", "seed"), ("seconds", "run time (s)"))
              if k in sel]
    trace = _trace_columns(sel.get("trace"))
    others = [row for k, v in sel.items() if k not in _SELECTION_KNOWN for row in _flat_rows({k: v})]
    return {
        "file": inputs.selection_path.name if inputs.selection_path else None,
        "method": method, "method_words": SELECTION_METHOD_WORDS.get(str(method), method),
        "measure": measure, "measure_words": SELECTION_MEASURE_WORDS.get(measure, measure),
        "settings": _flat_rows(sel.get("settings")), "search": search,
        "stop_reason": sel.get("stop_reason"), "cancelled": bool(sel.get("cancelled")),
        "chosen": chosen_ids, "n_chosen": len(chosen_ids), "random_ids": random_ids,
        "n_unknown": sum(1 for c in chosen_ids if c not in ids),
        "n_calibration": sum(1 for c in chosen_ids if c in cal_ids),
        "measures": _measure_table(sel, measure), "pool": pool, "filters": filters,
        "held": held_groups(sel.get("held_parameters")), "others": others,
        "trace_length": max((len(v) for v in trace.values()), default=0),
        "plot": _plots.selection_figure(trace, measure=measure) if trace else None,
    }


# --------------------------------------------------------------------------------------------------
# Summary and verdict.


def consistency_warnings(inputs: ReportInputs) -> list[str]:
    """Does the cell's recorded result belong to the cell as it is now?"""
    return [f"{m}: measurements.csv or cell.json changed after identification; identify again"
            for m in result_mismatches(inputs.cell, inputs.result)]


def summary_section(inputs: ReportInputs, ident: dict[str, Any], ident_ok: dict[str, Any],
                    cv: dict[str, Any] | None) -> dict[str, Any]:
    result = inputs.result
    v = result.get("verification") or {}
    n = int(v.get("n") or 0)
    noise = result.get("noise") or {}
    sigma_r = number_or_none(noise.get("orientation_rad"))
    n_points = points_per_pose(inputs.cell.config)
    floor_p = noise_floor_m(result, points_per_pose=n_points)
    # Noise alone gives a rotation-error norm of RMS sigma*sqrt(3) (isotropic, per-axis std sigma).
    floor_r = sigma_r * math.sqrt(3.0) if sigma_r and inputs.cell.kind == "pose" else None
    notes: list[str] = []
    warnings = consistency_warnings(inputs)
    if not ident_ok["full_rank"]:
        warnings.append(f"the Jacobian has rank {ident_ok['rank']} for {ident_ok['n_parameters']} parameters: "
                        "some parameter combinations are not observable from these poses")
    if result.get("outliers"):
        warnings.append(f"{len(result['outliers'])} calibration row(s) flagged as outliers (see Data summary)")
    recommended = (cv or {}).get("recommended_label") or (cv or {}).get("recommended")
    if recommended and recommended != fit_label(result):
        warnings.append(f"cross-validation recommends the {recommended} fit, the result used {fit_label(result)}")
    warnings.extend(ident["warnings"])
    figures = []
    if n:
        b, a = v.get("before") or {}, v.get("after") or {}
        for label, key, fmt, unit in (("position RMS", "position_rms_m", mm, "mm"),
                                      ("position max", "position_max_m", mm, "mm"),
                                      ("orientation RMS", "orientation_rms_rad", deg, "deg"),
                                      ("orientation max", "orientation_max_rad", deg, "deg")):
            bv, av = number_or_none(b.get(key)), number_or_none(a.get(key))
            if bv is None and av is None:
                continue
            change = (av - bv) / bv if bv and av is not None else None
            figures.append({"label": label, "before": fmt(bv), "after": fmt(av), "unit": unit, "change": change})
        before_r, after_r = number_or_none(b.get("orientation_rms_rad")), number_or_none(a.get("orientation_rms_rad"))
        if after_r is not None:
            text = f"Orientation RMS error: {deg(before_r)}\u00b0 before, {deg(after_r)}\u00b0 after"
            if floor_r:
                text += f" ({after_r / floor_r:.1f} times the noise-only {deg(floor_r)}\u00b0)"
            notes.append(text + ".")
        figures_title = f"verification ({n} poses)"
    else:
        figures_title = f"calibration rows, in-sample ({get_key(result, 'calibration', 'n')} poses)"
        cal = result.get("calibration") or {}
        for label, key, fmt, unit in (("position RMS", "position_rms_m", mm, "mm"),
                                      ("orientation RMS", "orientation_rms_rad", deg, "deg")):
            bv, av = number_or_none(get_key(cal, "before", key)), number_or_none(cal.get(key))
            if bv is None and av is None:
                continue
            change = (av - bv) / bv if bv and av is not None else None
            figures.append({"label": label, "before": fmt(bv), "after": fmt(av), "unit": unit, "change": change})
        used = next((r for r in (cv or {}).get("results", []) if r.get("label", r.get("subset")) == fit_label(result)),
                    None)
        if used is not None:
            held_out_m = get_key(used, "held_out", "position_rms_m")
            notes.append(f"No verification rows: cross-validation estimates the held-out position RMS of the "
                         f"{fit_label(result)} fit at {mm(held_out_m)} mm ({used.get('folds')} folds; section 8); "
                         "the figures above are in-sample residuals, which flatter the model.")
    judged = cell_verdict(result, inputs.cell.config)
    level, headline = judged.level, judged.headline
    if judged.next_step:
        notes.insert(0, judged.next_step)
    if inputs.cell.truth is not None:
        notes.append("This is a simulated cell: truth.json holds the true parameters. This report does not use "
                     "them; every figure comes from the measured rows, as for a real cell.")
    return {"level": level, "headline": headline, "notes": notes, "figures": figures, "warnings": warnings,
            "figures_title": figures_title,
            "floor_position_m": floor_p, "floor_orientation_rad": floor_r,
            "noise_given": bool(noise.get("given"))}
