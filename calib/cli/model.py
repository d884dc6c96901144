"""robocal robots and robocal model: the robot library, and showing, converting and exporting a kinematic model."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from calib.cli import command
from calib.errors import CalibrationError


def _robots_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable output")


@command("robots", "list the robot library")(_robots_args)
def robots_cmd(args: argparse.Namespace) -> int:
    from calib.models.robots import ROBOTS

    rows = []
    for key, entry in ROBOTS.items():
        model = entry.nominal()
        rows.append({"key": key, "title": entry.title, "source": entry.source, "convention": model.convention,
                     "joints": "".join("R" if j.kind == "revolute" else "P" for j in model.joints),
                     "complete_count": model.complete_count()})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(f"{r['key']:16s} {r['joints']:8s} {r['convention']:6s} {r['complete_count']:3d} params  "
                  f"{r['title']} ({r['source']})")
    return 0


def _model_args(p: argparse.ArgumentParser) -> None:
    from calib.models import CONVENTIONS

    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--robot", help="robot library key")
    src.add_argument("--cell", type=Path, help="a cell directory: its nominal robot")
    src.add_argument("--model", type=Path, help="a model.json file")
    p.add_argument("--to", choices=CONVENTIONS, help="convert to this convention (FK is checked)")
    p.add_argument("--out", type=Path, help="write the model as model.json")
    p.add_argument("--export-urdf", type=Path, help="write the model as a URDF with primitive geometry")


@command("model", "show, check, convert and export a kinematic model")(_model_args)
def model_cmd(args: argparse.Namespace) -> int:
    from calib.cell import load_cell
    from calib.io import save_json_atomic, write_text_atomic
    from calib.models import (
        convert,
        max_fk_difference,
        model_from_dict,
        model_to_dict,
        random_configurations,
        urdf_from_model,
    )
    from calib.models.robots import robot

    if args.robot:
        model, name = robot(args.robot).nominal(), args.robot
    elif args.cell:
        cell = load_cell(args.cell)
        model, name = cell.robot_model(), cell.name
    else:
        try:
            data = json.loads(args.model.read_text())
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"cannot read {args.model}: {exc}") from exc
        model, name = model_from_dict(data, where=str(args.model)), data.get("name", args.model.stem)
    if args.to:
        converted = convert(model, args.to)
        dp, dr = max_fk_difference(model, converted, random_configurations(model, 200, np.random.default_rng(0)))
        print(f"converted {model.convention} -> {args.to}: FK agrees to {dp:.1e} m, {dr:.1e} rad on 200 "
              "random configurations")
        model = converted
    print(f"{name}: {model.convention}, joints {''.join('R' if j.kind == 'revolute' else 'P' for j in model.joints)}"
          f", {model.n_params} parameters, complete set {model.complete_count()}")
    redundant = model.redundant()
    for pname, unit, value in zip(model.param_names, model.param_units, model.nominal, strict=True):
        role = f"  (fixed: {redundant[pname]})" if pname in redundant else ""
        print(f"  {pname:24s} {value: .9g} {unit}{role}")
    for s in model.singularities():
        print(f"warning: {s.message}", file=sys.stderr)
    if args.out:
        save_json_atomic(args.out, model_to_dict(model, name=name))
        print(f"wrote {args.out}")
    if args.export_urdf:
        write_text_atomic(args.export_urdf, urdf_from_model(model, name=str(name)))
        print(f"wrote {args.export_urdf}")
    return 0
