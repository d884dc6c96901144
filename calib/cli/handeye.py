"""robocal handeye: the camera mount (book ch. 8, 10) from a pose list or a cell; robocal base: the robot's base
from measured positions (ch. 9)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.cli import command
from calib.cli._common import check_output

if TYPE_CHECKING:
    from calib.handeye import CellHandEye, HandEyeResult


def _handeye_args(p: argparse.ArgumentParser) -> None:
    from calib.handeye import METHODS, SETUPS

    p.add_argument("poses", type=Path, help="pose list CSV: id, x,y,z,qw,qx,qy,qz (T_base_flange, m), "
                                            "cam_x,...,cam_qz (T_camera_target, as solvePnP gives it); or a cell "
                                            "directory (or its cell.json): an image cell, whose images are measured "
                                            "by PnP, or a pose cell")
    p.add_argument("--setup", choices=list(SETUPS),
                   help="eye-in-hand: camera on the flange, target fixed; eye-to-hand: camera fixed, target on "
                        "the flange (required for a pose list; a cell's measurement.mount gives it)")
    p.add_argument("--model", choices=["nominal", "identified"], default="nominal",
                   help="for a cell: the flange poses from the nominal robot (default) or the identified one "
                        "(--result, default the cell's latest identification)")
    p.add_argument("--result", type=Path, help="for a cell: the identification result.json whose robot gives the "
                                               "flange poses (implies --model identified)")
    p.add_argument("--method", choices=[*METHODS, "all"],
                   help="default: the weighted refinement of AX=YB over all poses from the closed forms' "
                        "consensus; all: every method side by side (the top level keeps the default's answer)")
    for who in ("robot", "camera"):
        p.add_argument(f"--{who}-noise-mm", type=float, help=f"{who} pose position noise std per axis, mm "
                                                              "(default: estimated from the residuals)")
        p.add_argument(f"--{who}-noise-mrad", type=float, help=f"{who} pose orientation noise std per axis, mrad")
    p.add_argument("--out", required=True, type=Path, help="handeye.json to write")


def _pose_words(T: np.ndarray) -> str:
    from calib import se3

    tu = np.rad2deg(se3.rotation_log(T[:3, :3]))
    return (f"t = ({', '.join(f'{x * 1e3:.2f}' for x in T[:3, 3])}) mm, theta-u = "
            f"({', '.join(f'{x:.3f}' for x in tu)}) deg")


def _std_words(std: np.ndarray) -> str:
    return (f"std ({', '.join(f'{x * 1e3:.3f}' for x in std[:3])}) mm, "
            f"({', '.join(f'{np.rad2deg(x):.4f}' for x in std[3:])}) deg")


def _noise_words(name: str, value: float) -> str:
    if name.endswith("_m"):
        return f"{value * 1e3:.3f} mm"
    if name.endswith("_rad"):
        return f"{value * 1e3:.3f} mrad"
    return f"{value:.3f}"  # a scale factor of the given covariances


def print_result(result: HandEyeResult, doc: dict[str, Any]) -> None:
    """The answer, its std, the methods side by side, the degeneracy status and the advice on more poses."""
    x_name, y_name = result.names
    print(f"{result.setup}, {len(result.ids)} poses, "
          f"method {result.method}")
    print(f"  poses: {result.degeneracy.summary()}")
    for name, T, std in ((x_name, result.X, result.std[:6]), (y_name, result.Y, result.std[6:])):
        print(f"  {name}: {_pose_words(T)}")
        print(f"  {' ' * len(name)}  {_std_words(std)}")
    res = doc["residuals"]
    unc = doc["uncertainty"]
    noise = ", ".join(f"{k} {_noise_words(k, v)}" for k, v in unc["noise_components"].items())
    print(f"  residuals: {res['position_rms_m'] * 1e3:.3f} mm, {np.rad2deg(res['orientation_rms_rad']):.4f} deg "
          f"RMS over the poses; noise {unc['noise_source']}{': ' + noise if noise else ''}")
    worst = max(res["per_pose"], key=lambda r: r["position_m"])
    print(f"  largest residual: pose {worst['id']!r}, {worst['position_m'] * 1e3:.3f} mm, "
          f"{np.rad2deg(worst['orientation_rad']):.4f} deg")
    if "methods" in doc:
        print(f"  methods (distance from {result.method}: {x_name} mm / deg, {y_name} mm / deg, in predicted std):")
        for method, entry in doc["methods"].items():
            if "error" in entry:
                print(f"    {method:15s} no answer: {entry['error']}")
                continue
            d = entry["distance"]
            flag = "  disagrees beyond the noise" if d["disagrees"] else ""
            cells = "   ".join(f"{d[n]['position_m'] * 1e3:8.3f} / {np.rad2deg(d[n]['orientation_rad']):7.4f}"
                               for n in (x_name, y_name))
            print(f"    {method:15s} {cells}   {d['max_sigma']:6.1f} sigma{flag}")
    mp = doc.get("more_poses")
    if mp is not None and (mp["n_poses"] <= 10 or result.degeneracy.warnings):
        now = mp["now"]
        keys = (f"{x_name}.position_m", f"{x_name}.orientation_rad")

        def words(s: dict[str, float]) -> str:
            return f"{s[keys[0]] * 1e3:.3f} mm, {np.rad2deg(s[keys[1]]):.4f} deg"

        print(f"  more poses: {x_name} std now {words(now)}; with {2 * mp['n_poses']} poses of the same spread "
              f"{words(mp['twice_the_poses_same_spread'])}; with {mp['n_poses']} poses turned by up to "
              f"{np.rad2deg(mp['wider_spread_rad']):.0f} deg {words(mp['same_count_wider_spread'])}, with "
              f"{2 * mp['n_poses']} {words(mp['twice_the_poses_wider_spread'])}")


@command("handeye", "solve the camera mount (hand/eye AX=XB, base and tool AX=YB) from a pose list or a cell"
         )(_handeye_args)
def handeye_cmd(args: argparse.Namespace) -> int:
    from calib.handeye import HandEyeError, Noise, calibrate_hand_eye, read_pose_csv, result_to_json
    from calib.io import save_json_atomic

    check_output(args.out, "--out")
    source = None
    if args.poses.is_dir() or args.poses.name == "cell.json":
        source = _cell_data(args)
        data, setup = source.data, source.setup
    else:
        if args.setup is None:
            raise HandEyeError("a pose list does not say where the camera is: give --setup eye-in-hand (camera on "
                               "the flange) or --setup eye-to-hand (camera fixed)")
        if args.result is not None or args.model != "nominal":
            raise HandEyeError("--model and --result choose the robot for a cell's joints; a pose list already "
                               "holds the flange poses")
        data, setup = read_pose_csv(args.poses), args.setup
    given = [args.robot_noise_mm, args.robot_noise_mrad, args.camera_noise_mm, args.camera_noise_mrad]
    noise = None
    if any(v is not None for v in given):
        rp, rr, cp, cr = ((v or 0.0) * 1e-3 for v in given)
        noise = Noise(rp, rr, cp, cr)
    compare = args.method == "all"
    result = calibrate_hand_eye(data, setup, None if compare else args.method, noise=noise,
                                compare_all=compare)
    doc = result_to_json(result, data)
    if source is not None:
        doc["source"] = {"cell": str(args.poses), **source.to_json()}
    save_json_atomic(args.out, doc)
    print_result(result, doc)
    print(f"wrote {args.out}")
    return 0


def _cell_data(args: argparse.Namespace) -> CellHandEye:
    """The cell's pose pairs, with the rows left out and where the poses came from printed."""
    from calib.cell import RESULT_FILE, load_cell
    from calib.cell._files import read_json_object
    from calib.errors import CalibrationError
    from calib.handeye import hand_eye_data_from_cell

    cell = load_cell(args.poses)
    result = None
    if args.result is not None or args.model == "identified":
        assert cell.path is not None
        path = args.result or cell.path / str(cell.config.get("latest_identification") or RESULT_FILE)
        if not path.is_file():
            raise CalibrationError(f"{path} not found: identify the cell first (robocal identify CELL) or give "
                                   "--result RESULT.json")
        result = read_json_object(path, path.name)
    source = hand_eye_data_from_cell(cell, setup=args.setup, result=result)
    print(f"{cell.name}: {source.data.n} pose pairs; camera poses: {source.camera_source}; flange poses: "
          f"{source.flange_source}")
    for row in source.left_out:
        print(f"  left out {row.id}: {row.reason}")
    return source


def _base_args(p: argparse.ArgumentParser) -> None:
    from calib.handeye._base import BASE_METHODS

    p.add_argument("cell", type=Path, help="cell directory (or its cell.json): measured positions of the tool point")
    p.add_argument("--method", default="svd", choices=[*BASE_METHODS, "all"],
                   help="svd (default), horn (quaternion eigenvector), gibbs (the book's linear Gibbs-vector "
                        "method), or all side by side")
    p.add_argument("--tool-xyz", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the measured point in the model's tool frame, m (chapter 9 needs it known; default 0)")
    p.add_argument("--out", required=True, type=Path, help="base.json to write")


@command("base", "the robot's base from measured positions and the nominal model (book ch. 9)")(_base_args)
def base_cmd(args: argparse.Namespace) -> int:
    from calib.cell import load_cell
    from calib.errors import CalibrationError
    from calib.handeye._base import BASE_METHODS, base_from_points
    from calib.io import save_json_atomic

    check_output(args.out, "--out")
    cell = load_cell(args.cell)
    if cell.kind == "image":
        raise CalibrationError(f"{args.cell} is an image cell: measure it into poses first (robocal measure CELL "
                               "--out POSE_CELL)")
    model = cell.robot_model()
    tool = np.array([*args.tool_xyz, 1.0])
    measured = cell.measured
    fit_rows = np.flatnonzero(measured & (cell.splits_array == "calibration"))
    check_rows = np.flatnonzero(measured & (cell.splits_array == "verification"))
    u_all = (model.fk(None, cell.q) @ tool)[:, :3]
    methods = BASE_METHODS if args.method == "all" else (args.method,)
    doc: dict[str, Any] = {"format": "robocal-base/1", "cell": cell.name, "tool_xyz_m": list(args.tool_xyz),
                           "methods": {}}
    print(f"{cell.name}: base from {len(fit_rows)} measured positions (book ch. 9), "
          f"{len(check_rows)} held out")
    for method in methods:
        fit = base_from_points(u_all[fit_rows], cell.positions[fit_rows], cell.weights[fit_rows], method=method)
        entry: dict[str, Any] = {"T_world_base": fit.T.tolist(), "calibration": fit.summary(),
                                 "position_std_m": np.sqrt(np.diag(fit.covariance)[:3]).tolist(),
                                 "orientation_std_rad": np.sqrt(np.diag(fit.covariance)[3:]).tolist()}
        line = (f"  {method:6s} {_pose_words(fit.T)}; residual RMS {entry['calibration']['rms_m'] * 1e3:.3f} mm")
        if len(check_rows):
            e = np.linalg.norm(cell.positions[check_rows] - (u_all[check_rows] @ fit.T[:3, :3].T + fit.T[:3, 3]),
                               axis=1)
            entry["verification"] = {"n": len(e), "mean_m": float(e.mean()), "max_m": float(e.max()),
                                     "std_m": float(e.std())}
            line += f"; held out mean {e.mean() * 1e3:.3f} mm, max {e.max() * 1e3:.3f} mm"
        doc["methods"][method] = entry
        print(line)
    first = doc["methods"][methods[0]]
    doc["method"] = methods[0]
    doc["T_world_base"] = first["T_world_base"]
    save_json_atomic(args.out, doc)
    print(f"wrote {args.out} (T_world_base: the nominal model's frame in the measurement frame)")
    return 0
