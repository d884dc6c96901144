"""Board images at true scale: the pattern raster (shared with the renderer), the printable sheet, PNG and PDF.

:func:`board_pattern` draws a board's pattern with its white quiet zone at a given resolution, with the
squares (or marker bits) a whole number of pixels wide so that every edge and corner lies on a pixel
boundary; it says where the board frame lies in the raster. :func:`board_sheet` adds the board's
dimensions and a 50 mm check ruler under the pattern; :func:`write_board_files` writes board.json, a PNG
(its pHYs chunk states the pixel pitch) and a one-page PDF whose page is the sheet's true size, so that
printing it at 100 % (actual size, no fit-to-page) gives the stated square size.

Raster coordinates follow OpenCV's: pixel (col, row) has its centre at (u, v) = (col, row), so a
board point (x, y, 0) (board frame, m) lies at (u, v) = origin_px + px_per_m * (x, y).
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.camera._board import Board, aruco_dictionary, write_board

Image = npt.NDArray[np.uint8]
Array = npt.NDArray[np.float64]
MM_PER_INCH = 25.4
#: The check ruler printed on every sheet, m.
RULER_M = 0.050
#: Subsamples per pixel side when drawing circles (their anti-aliased edge).
_CIRCLE_SUBSAMPLES = 4


@dataclass(frozen=True, eq=False)
class BoardPattern:
    """A board drawn as a grey raster (0 black, 255 white).

    Attributes:
        image: (H, W) uint8 the raster.
        px_per_m: its resolution, pixels per metre on the board (exact: the squares are whole pixels).
        origin_px: (2,) where the board frame's origin (point 0, or a marker's centre) lies, (u, v) px.
    """

    image: Image
    px_per_m: float
    origin_px: Array

    def px_from_board(self, xy_m: npt.ArrayLike) -> Array:
        """(..., 2) raster (u, v) px of board-frame points (..., 2) (x, y) m."""
        return self.origin_px + self.px_per_m * np.asarray(xy_m, dtype=np.float64)


def _unit_px(board: Board, px_per_m: float) -> tuple[float, int]:
    """The board's drawing unit (square, spacing or marker side), m, and its whole number of pixels."""
    if board.type == "marker":
        assert board.size is not None and board.dictionary is not None
        bits = aruco_dictionary(board.dictionary).markerSize + 2
        return board.size, bits * max(1, round(board.size * px_per_m / bits))
    return board.square, max(4, round(board.square * px_per_m))


def board_pattern(board: Board, px_per_m: float) -> BoardPattern:
    """The board's pattern with its white quiet zone at about `px_per_m` pixels per metre.

    The resolution is adjusted so that a square (ChArUco, chessboard), the grid spacing (circle grids) or
    the marker's bit (marker) is a whole number of pixels; BoardPattern.px_per_m is the one used.
    Chessboards are drawn with their top-left square black (DESIGN.md 4a's point-0 rule), ChArUco boards
    by OpenCV (CharucoBoard.generateImage, in the layout `legacy` selects), markers by
    cv2.aruco.generateImageMarker, circles with an anti-aliased edge (area coverage).

    Args:
        board: the board.
        px_per_m: the wanted resolution (300 dpi is 11811 px/m).

    Returns:
        The raster and where the board frame lies in it.
    """
    import cv2

    unit_m, cell = _unit_px(board, px_per_m)
    ppm = cell / unit_m
    if board.type == "chessboard":
        n_x, n_y = board.cols + 1, board.rows + 1  # squares
        margin = cell
        squares = (np.add.outer(np.arange(n_y), np.arange(n_x)) % 2).astype(np.uint8) * 255
        image = np.full((n_y * cell + 2 * margin, n_x * cell + 2 * margin), 255, np.uint8)
        image[margin:margin + n_y * cell, margin:margin + n_x * cell] = np.repeat(np.repeat(squares, cell, 0), cell, 1)
        origin = margin + cell - 0.5
        return BoardPattern(image, ppm, np.array([origin, origin]))
    if board.type == "charuco":
        margin = max(cell // 2, 1)
        cv_board = opencv_charuco_board(board)
        size = (board.cols * cell + 2 * margin, board.rows * cell + 2 * margin)
        image = cv_board.generateImage(size, marginSize=margin, borderBits=1)
        origin = margin + cell - 0.5  # OpenCV's origin is the outer corner, ours the first inner one
        return BoardPattern(np.ascontiguousarray(image, np.uint8), ppm, np.array([origin, origin]))
    if board.type == "marker":
        assert board.dictionary is not None and board.id is not None
        dictionary = aruco_dictionary(board.dictionary)
        bit = cell // (dictionary.markerSize + 2)
        margin = 2 * bit  # a white quiet zone two bits wide
        marker = cv2.aruco.generateImageMarker(dictionary, board.id, cell, borderBits=1)
        image = np.full((cell + 2 * margin, cell + 2 * margin), 255, np.uint8)
        image[margin:margin + cell, margin:margin + cell] = marker
        centre = margin + 0.5 * cell - 0.5
        return BoardPattern(image, ppm, np.array([centre, centre]))
    return _circle_pattern(board, ppm)


def _circle_pattern(board: Board, ppm: float) -> BoardPattern:
    lo, hi = board.extent()
    width, height = np.round((hi - lo) * ppm).astype(int)
    origin = -lo * ppm - 0.5
    coverage = np.zeros((height, width))
    radius_px = board.circle_radius * ppm
    n = _CIRCLE_SUBSAMPLES
    offsets = (np.arange(n) + 0.5) / n - 0.5
    for centre in origin + board.object_points()[:, :2] * ppm:
        u0, v0 = np.floor(centre - radius_px - 1).astype(int)
        u1, v1 = np.ceil(centre + radius_px + 1).astype(int) + 1
        us = np.arange(u0, u1)[None, :, None, None] + offsets[None, None, None, :]
        vs = np.arange(v0, v1)[:, None, None, None] + offsets[None, None, :, None]
        inside = (us - centre[0]) ** 2 + (vs - centre[1]) ** 2 <= radius_px**2
        coverage[v0:v1, u0:u1] += inside.mean(axis=(2, 3))
    image = np.round(255.0 * (1.0 - np.clip(coverage, 0.0, 1.0))).astype(np.uint8)
    return BoardPattern(image, ppm, origin)


def opencv_charuco_board(board: Board) -> Any:
    """The cv2.aruco.CharucoBoard of a charuco Board (OpenCV's frame: origin at the outer corner)."""
    import cv2

    assert board.type == "charuco" and board.marker is not None and board.dictionary is not None
    cv_board = cv2.aruco.CharucoBoard((board.cols, board.rows), board.square, board.marker,
                                      aruco_dictionary(board.dictionary))
    cv_board.setLegacyPattern(board.legacy)
    return cv_board


def board_sheet(board: Board, *, dpi: float = 300.0) -> BoardPattern:
    """The printable sheet: the pattern at about `dpi`, with the board's dimensions and a 50 mm check ruler.

    Returns:
        The sheet as a BoardPattern (the board frame lies in it as in the pattern).
    """
    import cv2

    pattern = board_pattern(board, dpi / (MM_PER_INCH * 1e-3))
    ppm = pattern.px_per_m
    mm = ppm * 1e-3
    lines = [board.describe(),
             f"print at 100 % (actual size, no fit to page): the ruler below must measure {RULER_M * 1e3:g} mm",
             f"robocal board, {ppm * MM_PER_INCH * 1e-3:.2f} dpi"]
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = 3.0 * mm / 22.0  # Hershey simplex capitals are 22 units tall at scale 1: 3 mm letters
    thickness = max(1, round(0.35 * mm))
    line_h = round(6.0 * mm)
    text_w = max(cv2.getTextSize(t, font, scale, thickness)[0][0] for t in lines)
    pad = round(8.0 * mm)
    ruler_w = round(RULER_M * ppm)
    strip_h = pad + len(lines) * line_h + round(14.0 * mm) + pad
    height, width = pattern.image.shape
    sheet_w = max(width, text_w + 2 * pad, ruler_w + 2 * pad)
    sheet = np.full((height + strip_h, sheet_w), 255, np.uint8)
    left = (sheet_w - width) // 2
    sheet[:height, left:left + width] = pattern.image
    y = height + pad
    for text in lines:
        y += line_h
        cv2.putText(sheet, text, (pad, y), font, scale, 0, thickness, cv2.LINE_AA)
    # The ruler: a bar with a tick every mm (long every 5 and 10 mm), labelled every 10 mm.
    y0 = y + round(4.0 * mm)
    sheet[y0:y0 + thickness, pad:pad + ruler_w + thickness] = 0
    for k in range(round(RULER_M * 1e3) + 1):
        x = pad + round(k * mm)
        tick = 6.0 if k % 10 == 0 else 4.0 if k % 5 == 0 else 2.5
        sheet[y0:y0 + round(tick * mm), x:x + thickness] = 0
        if k % 10 == 0:
            cv2.putText(sheet, str(k), (x - round(mm), y0 + round(9.5 * mm)), font, 0.7 * scale, 0, thickness,
                        cv2.LINE_AA)
    return BoardPattern(sheet, ppm, pattern.origin_px + np.array([left, 0.0]))


def png_bytes(image: Image, px_per_m: float) -> bytes:
    """A grey PNG of `image` whose pHYs chunk states `px_per_m` (so viewers and printers know its true size)."""
    import cv2

    ok, encoded = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("OpenCV could not encode the PNG")
    data = encoded.tobytes()
    ppm = round(px_per_m)
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)  # unit 1: pixels per metre
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_ihdr = 8 + 4 + 4 + 13 + 4  # signature, then IHDR's length, type, 13 data bytes and CRC
    return data[:end_of_ihdr] + chunk + data[end_of_ihdr:]


def pdf_bytes(image: Image, px_per_m: float) -> bytes:
    """A one-page PDF showing `image` at its true size (`px_per_m` pixels per metre), grey, lossless."""
    height, width = image.shape
    points_per_m = 72.0 / (MM_PER_INCH * 1e-3)
    w_pt, h_pt = width / px_per_m * points_per_m, height / px_per_m * points_per_m
    pixels = zlib.compress(np.ascontiguousarray(image).tobytes(), 9)
    content = f"q {w_pt:.4f} 0 0 {h_pt:.4f} 0 0 cm /Im0 Do Q".encode("ascii")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w_pt:.4f} {h_pt:.4f}] "
         "/Resources << /XObject << /Im0 4 0 R >> >> /Contents 5 0 R >>").encode("ascii"),
        (f"<< /Type /XObject /Subtype /Image /Width {width} /Height {height} /ColorSpace /DeviceGray "
         f"/BitsPerComponent 8 /Filter /FlateDecode /Length {len(pixels)} >>\nstream\n").encode("ascii")
        + pixels + b"\nendstream",
        f"<< /Length {len(content)} >>\nstream\n".encode("ascii") + content + b"\nendstream",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for number, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += f"{number} 0 obj\n".encode("ascii") + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode("ascii")
    out += b"".join(f"{offset:010d} 00000 n \n".encode("ascii") for offset in offsets)
    out += f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n".encode("ascii")
    return bytes(out)


@dataclass(frozen=True)
class BoardFiles:
    """What :func:`write_board_files` wrote.

    Attributes:
        board_json: the board description.
        png: the sheet as a PNG.
        pdf: the sheet as a one-page PDF at true size.
        px_per_m: the sheet's resolution, pixels per metre.
        page_size_m: (width, height) of the PDF page, m.
    """

    board_json: Path
    png: Path
    pdf: Path
    px_per_m: float
    page_size_m: tuple[float, float]


def write_board_files(board: Board, out_dir: str | os.PathLike[str], *, dpi: float = 300.0) -> BoardFiles:
    """Write board.json, board.png and board.pdf (the sheet of :func:`board_sheet`) into `out_dir`.

    Raises:
        CellError: a file cannot be written.
    """
    from calib.io import write_bytes_atomic

    out = Path(out_dir)
    sheet = board_sheet(board, dpi=dpi)
    png, pdf = out / "board.png", out / "board.pdf"
    json_path = write_board(board, out / "board.json")
    write_bytes_atomic(png, png_bytes(sheet.image, sheet.px_per_m))
    write_bytes_atomic(pdf, pdf_bytes(sheet.image, sheet.px_per_m))
    height, width = sheet.image.shape
    return BoardFiles(json_path, png, pdf, sheet.px_per_m, (width / sheet.px_per_m, height / sheet.px_per_m))
