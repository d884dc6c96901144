"""robocal board make: write a calibration board's board.json, PNG and true-scale PDF (calib.camera._print)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from calib.cli import command
from calib.errors import CalibrationError

_LENGTH = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(mm|cm|m)?\s*")
_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def length_m(text: str) -> float:
    """A length given as "25mm", "2.5cm", "0.025m" or "0.025" (metres), in metres.

    A bare number above 1 is refused: it is almost surely millimetres written without the unit.
    """
    match = _LENGTH.fullmatch(text)
    if match is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a length; write it with its unit, such as 25mm or 0.025m")
    value, unit = float(match.group(1)), match.group(2)
    if unit is None and value > 1.0:
        raise argparse.ArgumentTypeError(f"{text} m is larger than a board; write {text}mm if you mean millimetres")
    return value * _TO_M[unit or "m"]


def _board_args(p: argparse.ArgumentParser) -> None:
    from calib.camera._board import BOARD_TYPES

    sub = p.add_subparsers(dest="board_command", required=True)
    make = sub.add_parser("make", help="write board.json, board.png and board.pdf (true scale) into a directory",
                          description="Write a calibration board: board.json (robocal-board/1), a PNG and a "
                                      "one-page PDF at true scale, with the dimensions and a 50 mm check ruler "
                                      "printed on it. Lengths take a unit: 25mm, 2.5cm or 0.025m.")
    make.add_argument("--type", required=True, choices=BOARD_TYPES, help="the kind of board")
    make.add_argument("--cols", type=int, help="chessboard: inner corners along a row; charuco: squares; circle "
                                               "grids: centres along a row")
    make.add_argument("--rows", type=int, help="the same down a column")
    make.add_argument("--square", type=length_m, help="square side (chessboard, charuco) or grid spacing (circles)")
    make.add_argument("--marker", type=length_m, help="charuco: the marker side (about 0.75 x square)")
    make.add_argument("--dictionary", help="charuco, marker: ArUco/AprilTag dictionary, such as DICT_5X5_100 or "
                                           "DICT_APRILTAG_36h11")
    make.add_argument("--legacy", action="store_true", help="charuco: OpenCV's pre-4.6 layout")
    make.add_argument("--dot-radius", type=length_m, help="dots (required), circles: the circle radius")
    make.add_argument("--id", type=int, help="marker: the marker's id in its dictionary")
    make.add_argument("--size", type=length_m, help="marker: the side of its black square")
    make.add_argument("--dpi", type=float, default=300.0, help="resolution of the PNG and PDF (default 300)")
    make.add_argument("--out", required=True, type=Path, help="directory to write the three files into")


@command("board", "make calibration boards: board.json, PNG and a PDF at true scale")(_board_args)
def board_cmd(args: argparse.Namespace) -> int:
    from calib.camera._board import REQUIRED_KEYS, Board
    from calib.camera._print import write_board_files

    if not 50.0 <= args.dpi <= 2400.0:
        raise CalibrationError(f"--dpi {args.dpi:g} is not a printer resolution; use 150 to 1200 (300 is usual)")
    if args.out.exists() and not args.out.is_dir():
        raise CalibrationError(f"--out {args.out} is a file; give a directory to write board.json, board.png and "
                               "board.pdf into")
    if args.type == "marker" and args.square is not None and args.size is None:
        raise CalibrationError("a marker has a size (its black square's side), not a square: use --size, such as "
                               "--size 48mm")
    missing = [f"--{key.replace('_', '-')}" for key in REQUIRED_KEYS[args.type] if getattr(args, key) is None]
    if missing:
        raise CalibrationError(f"a {args.type} board needs {', '.join(missing)}")
    board = Board(type=args.type, cols=args.cols or 0, rows=args.rows or 0, square=args.square or 0.0,
                  marker=args.marker, dictionary=args.dictionary, legacy=args.legacy, dot_radius=args.dot_radius,
                  id=args.id, size=args.size)
    args.out.mkdir(parents=True, exist_ok=True)
    files = write_board_files(board, args.out, dpi=args.dpi)
    w, h = files.page_size_m
    print(f"wrote {files.board_json}, {files.png}, {files.pdf}: {board.describe()}; page {w * 1e3:.1f} x "
          f"{h * 1e3:.1f} mm at {files.px_per_m * 0.0254:.2f} dpi. Print the PDF at 100 % (actual size) and check "
          "that the ruler measures 50 mm.")
    return 0
