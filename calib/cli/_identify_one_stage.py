"""robocal identify IMAGE_CELL --one-stage: robot and camera calibrated together from the image points
(calib.identify.calibrate_image_cell), printed beside the two-stage answer."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from calib.cli._common import StageBars, print_verdict

if TYPE_CHECKING:
    from calib.cell import Cell


def one_stage_cmd(args: argparse.Namespace, cell: Cell) -> int:
    from calib.errors import CalibrationError
    from calib.identify import calibrate_image_cell, one_stage_to_json, record_in_cell
    from calib.io import save_json_atomic, write_text_atomic
    from calib.models import urdf_from_model

    if cell.kind != "image":
        raise CalibrationError(f"--one-stage calibrates from image points; this cell measures {cell.kind}s (drop "
                               "--one-stage, or give the image cell it was measured from)")
    if args.params == "auto":
        raise CalibrationError("--one-stage takes a level for --params: tool, base-tool, offsets-lengths or complete")
    assert cell.path is not None
    with StageBars("one-stage") as bars:
        run = calibrate_image_cell(cell, convention=args.model, level=args.params, refine_camera=args.refine_camera,
                                   cross_validation=args.cross_validation, seed=args.seed,
                                   progress=lambda stage, iteration, cost: bars.update(stage, iteration, 100, cost))
    result = one_stage_to_json(run, cell_path=str(cell.path))
    save_json_atomic(args.out, result)
    if not args.no_record:
        record_in_cell(cell.path, result)
    if args.export_urdf:
        tool = "camera" if run.mount == "hand" else "board"
        write_text_atomic(args.export_urdf, urdf_from_model(run.after.world_urdf_model(), tool_link=tool,
                                                            name=f"{cell.name} (calibrated, one-stage)"))
    print_one_stage(result)
    print_verdict(result, cell.config, args.target_mm)
    return 0


def _pose(s: dict[str, Any] | None) -> str:
    if not s:
        return "n/a"
    return (f"{s['position_rms_m'] * 1e3:.4f} mm RMS (max {s['position_max_m'] * 1e3:.4f}), "
            f"{s['orientation_rms_rad'] * 1e3:.4f} mrad RMS")


def print_one_stage(r: dict[str, Any]) -> None:
    """The one-stage result in a few lines: the fit, the camera, the verification beside two-stage's."""
    obs = r["observability"]
    cond = "inf" if obs["cond"] is None else f"{obs['cond']:.4g}"
    cam = r["camera"]
    print(f"one-stage ({r['mount']} camera), {r['model']} model, level {r['level']}: {obs['n_parameters']} "
          f"parameters (rank {obs['rank']}, cond {cond}); {r['iterations']} iterations, {r['convergence']['reason']}")
    print(f"camera: refine {cam['mode']} ({', '.join(cam['refined']) or 'none'}); fx {cam['K'][0][0]:.3f} fy "
          f"{cam['K'][1][1]:.3f} cx {cam['K'][0][2]:.3f} cy {cam['K'][1][2]:.3f} px (prior fx "
          f"{cam['prior']['K'][0][0]:.3f} fy {cam['prior']['K'][1][1]:.3f} cx {cam['prior']['K'][0][2]:.3f} cy "
          f"{cam['prior']['K'][1][2]:.3f})")
    c = r["calibration"]
    print(f"calibration ({c['n']} views, {c['n_points']} points): {c['rms_px']:.4f} px RMS; poses "
          f"{c['position_rms_m'] * 1e3:.4f} mm RMS")
    v = r["verification"]
    if v["n"]:
        iv, two = r["image_verification"], r["two_stage"]
        print(f"verification ({v['n']} views) in the image: one-stage {iv['after']['rms_px']:.4f} px RMS (before "
              f"{iv['before']['rms_px']:.4f}); two-stage {two['image_verification']['rms_px']:.4f} px")
        print(f"verification poses: before {_pose(v['before'])}; after {_pose(v['after'])}; two-stage "
              f"{_pose(two['verification']['after'])}")
        tri, tri2 = r["triangulation"]["after"], two["triangulation"]
        if tri["n_points"]:
            print(f"verification 3-D (board points triangulated from the views): one-stage {tri['mean_m'] * 1e3:.4f} "
                  f"+- {tri['std_m'] * 1e3:.4f} mm; two-stage {tri2['mean_m'] * 1e3:.4f} +- {tri2['std_m'] * 1e3:.4f} "
                  "mm")
    cv = r.get("camera_cross_validation")
    if cv and cv["results"]:
        for res in cv["results"]:
            h = res["held_out"]
            print(f"cross-validation camera {res['mode']:10s} ({res['folds']} folds): held-out {h['rms_px']:.4f} px, "
                  f"poses {h['position_rms_m'] * 1e3:.4f} mm, {h['orientation_rms_rad'] * 1e3:.4f} mrad")
        helps = cv["refining_helps"]
        print(f"refining the intrinsics {'helps' if helps else 'does not help'} on these views (best held-out: "
              f"{cv['recommended']})")
    for w in r["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
