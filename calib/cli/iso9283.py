"""robocal iso9283: ISO 9283 pose accuracy and repeatability (AP, RP), distance accuracy (AD, RD), the
standard's test cube for the robot's workspace, and repeated visits simulated on a simulated cell's twin
(calib.compensate)."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib.cli import command
from calib.cli._common import check_output


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2, got {value}")
    return value


def _iso_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", type=Path, help="cell directory (or its cell.json), with an identification result")
    p.add_argument("--measurements", type=Path,
                   help="repeat.csv: pose, cycle, and the measured pose x,y,z,qw,qx,qy,qz (or x,y,z) in the cell's "
                        "world frame and units (with --simulate: written by the twin)")
    p.add_argument("--out", type=Path, help="ISO 9283 report JSON to write")
    p.add_argument("--plan", type=Path, help="write the test poses (id, joints, x,y,z,qw,qx,qy,qz) to this CSV")
    p.add_argument("--commanded", type=Path,
                   help="the plan the robot ran (a --plan CSV), for measurements of another plan than this command "
                        "generates")
    p.add_argument("--extended", type=int, metavar="N",
                   help="an extended test of at least N >= 100 poses on a grid in the cube, instead of the five")
    p.add_argument("--uncompensated", action="store_true",
                   help="plan the nominal robot's joints (the robot without calibration) instead of the calibrated "
                        "robot's")
    p.add_argument("--result", type=Path, help="identification result JSON (default: the cell's latest)")
    p.add_argument("--simulate", action="store_true",
                   help="measure the plan on the cell's digital twin (a simulated cell's truth.json) and write "
                        "--measurements")
    p.add_argument("--cycles", type=_positive_int, default=30, help="cycles per pose with --simulate (ISO: 30)")
    p.add_argument("--joint-noise-mrad", type=float, default=0.02,
                   help="joint repeatability of the twin, standard deviation, mrad")
    p.add_argument("--backlash-mrad", type=float, default=0.05, help="joint backlash of the twin, mrad")
    p.add_argument("--seed", type=int, default=0, help="seed of the twin's noise")


@command("iso9283", "ISO 9283 pose/distance accuracy and repeatability, its test cube, and twin repeat tests"
         )(_iso_args)
def iso9283_cmd(args: argparse.Namespace) -> int:
    import numpy as np

    from calib.cell import load_cell
    from calib.compensate import load_result, result_path_of, setup_from_result
    from calib.compensate._iso9283 import (
        iso9283_from_files,
        plan_test,
        read_poses_csv,
        simulate_repeats,
        write_plan_csv,
        write_repeats_csv,
    )
    from calib.errors import CalibrationError
    from calib.io import save_json_atomic

    for path, option in ((args.out, "--out"), (args.plan, "--plan")):
        check_output(path, option)
    if args.plan is None and args.measurements is None:
        raise CalibrationError("give --plan PLAN.csv to write the test poses, --measurements repeat.csv --out iso.json "
                               "to evaluate a test, or both with --simulate")
    if args.measurements is not None and args.out is None:
        raise CalibrationError("--measurements needs --out iso.json for the report")
    if args.simulate and args.measurements is None:
        raise CalibrationError("--simulate writes the twin's measurements: give --measurements repeat.csv")
    cell = load_cell(args.cell)
    setup = setup_from_result(cell, load_result(result_path_of(cell, args.result)))
    model = (setup.uncompensated or setup.controller.world_model()) if args.uncompensated else setup.identified
    plan = plan_test(model, setup.configurations, extended=args.extended)
    kinds = cell.resolved_joint_kinds()
    units = [cell.angle_unit if k == "revolute" else cell.length_unit for k in kinds]
    print(f"ISO 9283 test: {len(plan.ids)} poses in a cube of side {plan.side_m * 1e3:.1f} mm centred at "
          f"({', '.join(f'{v * 1e3:.1f}' for v in plan.centre)}) mm, joints of the "
          f"{'nominal' if args.uncompensated else 'calibrated'} robot")
    if args.plan is not None:
        write_plan_csv(args.plan, plan, cell.joint_names, units, cell.length_unit)
        print(f"wrote the test poses to {args.plan}")
    if args.measurements is None:
        return 0
    if args.simulate:
        from calib.models import model_from_dict

        if cell.truth is None:
            raise CalibrationError("--simulate needs a simulated cell (truth.json); measure the robot instead")
        truth = model_from_dict(cell.truth["model"], where="truth.json model")
        from calib.sim import NoiseModel

        noise = cell.truth.get("noise") or {}
        sensor = NoiseModel(float(noise.get("position_m", 0.0)), float(noise.get("orientation_rad", 0.0)),
                            noise.get("distribution", "uniform"))
        rng = np.random.default_rng(args.seed)
        reached = simulate_repeats(lambda q: sensor.apply_to_poses(truth.fk(None, q), rng), plan.q, args.cycles,
                                   rng, joint_noise_rad=args.joint_noise_mrad * 1e-3,
                                   backlash_rad=args.backlash_mrad * 1e-3)
        check_output(args.measurements, "--measurements")
        write_repeats_csv(args.measurements, plan.ids, reached, cell.length_unit)
        print(f"wrote {args.cycles} twin cycles per pose to {args.measurements}")
    ids, Tc = plan.ids, plan.Ts_world_tool
    if args.commanded is not None:
        cids, _, Tc, _ = read_poses_csv(args.commanded, "id", cell.length_unit)
        ids = tuple(cids)
    rids, _, Ts, position_only = read_poses_csv(args.measurements, "pose", cell.length_unit)
    report = iso9283_from_files(ids, Tc, rids, Ts, position_only)
    report["plan"] = {"side_m": plan.side_m, "centre_m": plan.centre.tolist(),
                      "robot": "nominal" if args.uncompensated else "calibrated"}
    save_json_atomic(args.out, report)
    s = report["summary"]
    orient = "" if s["AP_abc_max_rad"] is None else \
        (f"; orientation AP max {max(s['AP_abc_max_rad']) * 1e3:.4f} mrad, RP max "
         f"{max(s['RP_abc_max_rad']) * 1e3:.4f} mrad")
    dist = "" if s["AD_p_max_m"] is None else \
        f"; distance AD {s['AD_p_max_m'] * 1e3:.4f} mm, RD {s['RD_p_max_m'] * 1e3:.4f} mm"
    print(f"{len(report['poses'])} poses: AP_p max {s['AP_p_max_m'] * 1e3:.4f} mm, RP_l max "
          f"{s['RP_l_max_m'] * 1e3:.4f} mm{orient}{dist}; wrote {args.out}")
    return 0
