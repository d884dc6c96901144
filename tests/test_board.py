"""Boards (calib.camera._board): object points per DESIGN.md 4a, board.json round trip and errors, and
`robocal board make` (calib.camera._print): board.json, a PNG whose pixel pitch gives the square size,
and a PDF whose page prints the sheet at true size."""

from __future__ import annotations

import json
import re
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.camera._board import Board, BoardError, board_from_dict, read_board, write_board
from calib.camera._print import board_pattern, pdf_bytes
from calib.cli import main

BOARDS = [
    Board("chessboard", 9, 6, 0.025),
    Board("charuco", 7, 5, 0.04, marker=0.03, dictionary="DICT_5X5_100"),
    Board("charuco", 6, 8, 0.03, marker=0.021, dictionary="DICT_4X4_50", legacy=True),
    Board("circles", 7, 6, 0.03),
    Board("asymmetric-circles", 4, 11, 0.02),
    Board("dots", 10, 10, 0.01, dot_radius=0.001),
    Board("marker", dictionary="DICT_APRILTAG_36h11", id=10, size=0.048),
]


def test_object_points_follow_design_4a() -> None:
    chess = Board("chessboard", 9, 6, 0.025).object_points()
    assert chess.shape == (54, 3)
    for k in (0, 1, 8, 9, 53):  # point k = j*cols + i at (i*square, j*square, 0)
        j, i = divmod(k, 9)
        np.testing.assert_allclose(chess[k], [i * 0.025, j * 0.025, 0.0], atol=1e-15)
    charuco = Board("charuco", 7, 5, 0.04, marker=0.03, dictionary="DICT_5X5_100")
    pts = charuco.object_points()
    assert pts.shape == (24, 3)  # (cols-1) x (rows-1) inner corners
    for k in (0, 5, 6, 23):
        np.testing.assert_allclose(pts[k], [(k % 6) * 0.04, (k // 6) * 0.04, 0.0], atol=1e-15)
    # OpenCV's own ChArUco corners are the same points from its outer-corner origin.
    from calib.camera._print import opencv_charuco_board

    cv = np.asarray(opencv_charuco_board(charuco).getChessboardCorners(), dtype=np.float64)  # type: ignore[attr-defined]
    np.testing.assert_allclose(cv - [0.04, 0.04, 0.0], pts, atol=1e-8)  # OpenCV stores float32
    asym = Board("asymmetric-circles", 4, 11, 0.02).object_points()
    np.testing.assert_allclose(asym[[0, 1, 4, 5, 8]], [[0, 0, 0], [0.04, 0, 0], [0.02, 0.02, 0], [0.06, 0.02, 0],
                                                        [0, 0.04, 0]], atol=1e-15)
    circles = Board("circles", 7, 6, 0.03).object_points()
    np.testing.assert_allclose(circles[8], [0.03, 0.03, 0.0], atol=1e-15)
    marker = Board("marker", dictionary="DICT_APRILTAG_36h11", id=10, size=0.048).object_points()
    h = 0.024
    np.testing.assert_allclose(marker, [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], atol=1e-15)


@pytest.mark.parametrize("board", BOARDS, ids=lambda b: f"{b.type}{'-legacy' if b.legacy else ''}")
def test_board_json_round_trip(board: Board, tmp_path: Path) -> None:
    path = write_board(board, tmp_path / "board.json")
    data = json.loads(path.read_text())
    assert data["format"] == "robocal-board/1" and data["units"] == "m" and data["type"] == board.type
    assert read_board(path) == board


def test_board_json_in_mm() -> None:
    board = board_from_dict({"format": "robocal-board/1", "type": "chessboard", "cols": 9, "rows": 6, "square": 23.6,
                             "units": "mm"})
    assert board.square == pytest.approx(0.0236, rel=1e-15)


F = {"format": "robocal-board/1"}


@pytest.mark.parametrize(("data", "match"), [
    ({"type": "chessboard", "cols": 9, "rows": 6, "square": 0.025}, '"format" must be "robocal-board/1"'),
    ({**F, "type": "chessbord", "cols": 9, "rows": 6, "square": 0.025}, '"type" must be one of'),
    ({**F, "type": "chessboard", "cols": 9, "square": 0.025}, "needs rows"),
    ({**F, "type": "chessboard", "cols": 9.5, "rows": 6, "square": 0.025}, "whole number"),
    ({**F, "type": "chessboard", "cols": 9, "rows": 6, "square": -1}, "positive length"),
    ({**F, "type": "chessboard", "cols": 9, "rows": 6, "square": 25}, "larger than any board"),
    ({**F, "type": "chessboard", "cols": 8, "rows": 6, "square": 0.025}, "half turn"),
    ({**F, "type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, "marker": 0.01}, r"unknown key\(s\) marker"),
    ({**F, "type": "charuco", "cols": 7, "rows": 5, "square": 0.04, "marker": 0.05, "dictionary": "DICT_5X5_100"},
     "smaller than square"),
    ({**F, "type": "charuco", "cols": 20, "rows": 20, "square": 0.04, "marker": 0.03, "dictionary": "DICT_4X4_50"},
     "needs 200 markers"),
    ({**F, "type": "charuco", "cols": 7, "rows": 5, "square": 0.04, "marker": 0.03, "dictionary": "DICT_9X9"},
     "unknown marker dictionary"),
    ({**F, "type": "marker", "dictionary": "DICT_APRILTAG_36h11", "id": 600, "size": 0.048}, "from 0 to 586"),
    ({**F, "type": "dots", "cols": 10, "rows": 10, "square": 0.01}, "needs dot_radius"),
    ({**F, "type": "dots", "cols": 10, "rows": 10, "square": 0.01, "dot_radius": 0.006}, "would touch"),
    ({**F, "type": "chessboard", "cols": 9, "rows": 6, "square": 0.025, "units": "inch"}, '"units" must be'),
])
def test_board_json_errors_say_what_to_fix(data: dict[str, object], match: str, tmp_path: Path) -> None:
    path = tmp_path / "board.json"
    path.write_text(json.dumps(data))
    with pytest.raises(BoardError, match=match) as info:
        read_board(path)
    assert str(info.value).startswith("board.json: ")


def test_read_board_file_errors(tmp_path: Path) -> None:
    with pytest.raises(BoardError, match="file not found"):
        read_board(tmp_path / "board.json")
    (tmp_path / "board.json").write_text('{"format": "robocal-board/1", ')
    with pytest.raises(BoardError, match="not valid JSON"):
        read_board(tmp_path / "board.json")


@pytest.mark.parametrize("board", BOARDS, ids=lambda b: f"{b.type}{'-legacy' if b.legacy else ''}")
def test_pattern_is_drawn_at_true_scale(board: Board) -> None:
    """Each point of the board lands where px_from_board says, on a whole-pixel grid of squares."""
    pattern = board_pattern(board, 4000.0)
    img = pattern.image
    px = pattern.px_from_board(board.object_points()[:, :2])
    if board.type in ("circles", "asymmetric-circles", "dots"):
        # Each circle's ink centroid is its centre (the print has no perspective).
        r = int(np.ceil(board.circle_radius * pattern.px_per_m)) + 2
        for u, v in px[:5]:
            u0, v0 = round(u), round(v)
            ink = 255.0 - img[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1].astype(np.float64)
            yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
            np.testing.assert_allclose([(ink * xx).sum() / ink.sum() + u0, (ink * yy).sum() / ink.sum() + v0],
                                       [u, v], atol=0.02)
        return
    # Corners lie on pixel boundaries (half-integer coordinates) between squares or at a marker's edge.
    np.testing.assert_allclose(px % 1.0, 0.5, atol=1e-9)
    if board.type == "marker":
        u, v = px[0]
        assert img[int(v + 0.5), int(u + 0.5)] == 0 and img[int(v - 0.5), int(u - 0.5)] == 255
        return
    # Point 0's outer square (up-left of it) is black on a chessboard and on a ChArUco board in the current
    # layout; in the legacy layout with an even number of rows it is white (a marker's white rim there).
    u, v = px[0]
    up_left, down_right = img[int(v - 1.5), int(u - 1.5)], img[int(v + 1.5), int(u + 1.5)]
    up_right, down_left = img[int(v - 1.5), int(u + 1.5)], img[int(v + 1.5), int(u - 1.5)]
    dark = 255 if board.legacy and board.rows % 2 == 0 else 0
    assert (up_left, down_right, up_right, down_left) == (dark, dark, 255 - dark, 255 - dark)


def _png_px_per_m(data: bytes) -> float:
    at = data.index(b"pHYs")
    x, y, unit = struct.unpack(">IIB", data[at + 4:at + 13])
    assert unit == 1 and x == y
    assert zlib.crc32(data[at:at + 13]) & 0xFFFFFFFF == struct.unpack(">I", data[at + 13:at + 17])[0]
    return float(x)


def test_board_make_writes_three_files_at_true_scale(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "board"
    assert main(["board", "make", "--type", "chessboard", "--cols", "9", "--rows", "6", "--square", "25mm",
                 "--out", str(out)]) == 0
    assert "print the pdf at 100 %" in capsys.readouterr().out.lower()
    board = read_board(out / "board.json")
    assert board == Board("chessboard", 9, 6, 0.025)
    data = (out / "board.png").read_bytes()
    ppm = _png_px_per_m(data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    # Measure a square on the PNG: the black run along the first row of squares.
    ok, corners = cv2.findChessboardCorners(img, (9, 6))
    assert ok
    corners = corners.reshape(6, 9, 2)
    spacing_px = np.median(np.linalg.norm(np.diff(corners, axis=1), axis=-1))
    assert spacing_px / ppm == pytest.approx(0.025, rel=2e-3)  # corner detection to ~0.5 px in ~295 px
    # The exact figure: a square is a whole number of pixels, and pHYs states px per metre. Along the
    # middle of the first row of squares every black and white square is 295 px long.
    first_row = img[round(corners[0, 0, 1] - 0.5 * spacing_px)]
    runs = np.diff(np.nonzero(np.diff((first_row == 0).astype(int)))[0])
    assert len(runs) == 9 and set((runs / ppm).tolist()) == {0.025}  # 10 squares: 9 runs between 10 edges
    # The PDF page prints the whole sheet at that pitch: MediaBox (points) = pixels / ppm * 72 / 0.0254.
    pdf = (out / "board.pdf").read_bytes()
    assert pdf.startswith(b"%PDF-1.4") and pdf.rstrip().endswith(b"%%EOF")
    box = re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf)
    assert box is not None
    h, w = img.shape
    px_per_m = round(0.025 * 300 / 0.0254) / 0.025  # 295 px per 25 mm square: 11800 px/m, 299.72 dpi
    assert float(box.group(1)) == pytest.approx(w / px_per_m / 0.0254 * 72, abs=1e-3)
    assert float(box.group(2)) == pytest.approx(h / px_per_m / 0.0254 * 72, abs=1e-3)
    # Its image is the PNG's pixels, and the xref table points at every object.
    stream = re.search(rb"/Length (\d+) >>\nstream\n", pdf)
    assert stream is not None
    start = stream.end()
    assert np.array_equal(np.frombuffer(zlib.decompress(pdf[start:start + int(stream.group(1))]), np.uint8)
                          .reshape(h, w), img)
    xref = int(pdf.rsplit(b"startxref\n", 1)[1].split(b"\n")[0])
    offsets = [int(line.split()[0]) for line in pdf[xref:].split(b"\n")[3:8]]
    assert [pdf[o:o + 7] for o in offsets] == [f"{k} 0 obj".encode() for k in range(1, 6)]


def test_pdf_page_size_is_the_image_at_its_pitch() -> None:
    img = np.zeros((1181, 2362), np.uint8)  # 100 x 200 mm at 11811 px/m
    pdf = pdf_bytes(img, 11811.0)
    box = re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf)
    assert box is not None
    assert float(box.group(1)) == pytest.approx(0.2 / 0.0254 * 72, rel=1e-4)
    assert float(box.group(2)) == pytest.approx(0.1 / 0.0254 * 72, rel=1e-4)


def test_board_make_refuses_bad_boards(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = ["--out", str(tmp_path / "b")]
    with pytest.raises(SystemExit):  # argparse refuses the option itself
        main(["board", "make", "--type", "chessboard", "--cols", "9", "--rows", "6", "--square", "25", *out])
    assert "write 25mm if you mean millimetres" in capsys.readouterr().err
    assert main(["board", "make", "--type", "chessboard", "--cols", "8", "--rows", "6", "--square", "25mm", *out]) == 2
    assert "half turn" in capsys.readouterr().err
    assert main(["board", "make", "--type", "marker", "--dictionary", "DICT_APRILTAG_36h11", "--id", "3", "--square",
                 "40mm", *out]) == 2
    assert "use --size" in capsys.readouterr().err
    assert main(["board", "make", "--type", "charuco", "--cols", "7", "--square", "40mm", *out]) == 2
    assert "a charuco board needs --rows, --marker, --dictionary" in capsys.readouterr().err
    assert not (tmp_path / "b" / "board.json").exists()


def test_board_make_marker_and_charuco(tmp_path: Path) -> None:
    assert main(["board", "make", "--type", "marker", "--dictionary", "DICT_APRILTAG_36h11", "--id", "10", "--size",
                 "48mm", "--out", str(tmp_path / "m")]) == 0
    assert read_board(tmp_path / "m" / "board.json") == BOARDS[-1]
    assert main(["board", "make", "--type", "charuco", "--cols", "7", "--rows", "5", "--square", "4cm", "--marker",
                 "30mm", "--dictionary", "DICT_5X5_100", "--legacy", "--out", str(tmp_path / "c")]) == 0
    assert read_board(tmp_path / "c" / "board.json").legacy
    for name in ("board.png", "board.pdf"):
        assert (tmp_path / "c" / name).stat().st_size > 1000
