"""The book's chapter-2 simulation tables (Zhuang & Roth 1996, Tables 2.10.1-2.10.8), ours beside the book's.

The same study functions as tests/test_camera_book_tables.py, with more Monte Carlo trials; the docstrings
there say how each setup reads the book and why the numbers can only agree in size, not digit for digit.
Run: ``python -m tests.bench.bench_camera_book``.
"""

from __future__ import annotations

import sys

import numpy as np

from tests.test_camera_book_tables import (
    BOOK_2_10_1,
    BOOK_2_10_2,
    BOOK_2_10_3,
    BOOK_2_10_4,
    BOOK_2_10_5,
    BOOK_2_10_8,
    TABLE_2_10_7,
    calibration_times_s,
    near_parallel_study,
    table_2_10_1,
    table_2_10_2,
    table_2_10_3,
    two_view_errors_mm,
)

DELTA_C = ("0", "5.6", "11.3", "22.6")


def _rows(title: str, labels: tuple[str, ...], book: dict, ours: dict, fmt: str) -> None:
    print(title)
    print("  Delta C px " + "".join(f"{c:>26s}" for c in map(str, book)))
    for i, label in enumerate(labels):
        cells = "".join(f"{format(ours[c][i], fmt):>12s} (bk {format(book[c][i], fmt):>9s})" for c in book)
        print(f"  {label:>10s} {cells}")


def run() -> bool:
    _rows("Table 2.10.1: 3-D error (mm) vs image-centre offset, no noise, k per mm^2", DELTA_C, BOOK_2_10_1,
          table_2_10_1(), ".3g")
    _rows("Table 2.10.2: 3-D error (mm), k = 1e-4, uniform noise +-a px (200 trials)", DELTA_C, BOOK_2_10_2,
          table_2_10_2(200), ".3g")
    _rows("Table 2.10.3: mu (true 1.28627), single-camera rail method (50 trials)", DELTA_C, BOOK_2_10_3,
          table_2_10_3(50), ".6f")
    rng = np.random.default_rng(3)
    for name, offset, book in (("2.10.4 (test points on the calibration plane)", 0.0, BOOK_2_10_4),
                               ("2.10.5 (test points 20 mm off the plane)", 0.02, BOOK_2_10_5)):
        print(f"Table {name}: |error| mm, avg x y z, max x y z (500 trials)")
        for method in book:
            ours = two_view_errors_mm(method, offset, 500, rng)
            print(f"  {method:>9s} ours " + " ".join(f"{v:.4f}" for v in ours))
            print(f"  {'':>9s} book " + " ".join(f"{v:.4f}" for v in book[method]))
    print("Table 2.10.6: time per calibration, fast RAC / Tsai (book: 0.18, 0.17, 0.22)")
    for n in (10, 20, 30):
        tsai, fast = calibration_times_s(n, 300)
        print(f"  {n:3d} points: Tsai {tsai * 1e6:7.1f} us, fast RAC {fast * 1e6:7.1f} us, ratio {fast / tsai:.2f}")
    print("Tables 2.10.7-2.10.8: §V closed form on the five poses, 8 + 4 dots, uniform +-0.2 px (200 trials)")
    print("  test  d_alpha d_beta d_gamma (mrad, mean)  | verification mean x y, max x y px (book)")
    rng = np.random.default_rng(7)
    for i, (row, book) in enumerate(zip(TABLE_2_10_7, BOOK_2_10_8, strict=True)):
        estimates, residuals = near_parallel_study(row, 0.2, 200, rng)
        bias = (estimates[:, :3].mean(axis=0) - row[:3]) * 1e3
        print(f"  {i + 1}   " + " ".join(f"{b:7.2f}" for b in bias) + "   | "
              + " ".join(f"{r:.3f}" for r in residuals) + "  (" + " ".join(f"{b:.3f}" for b in book) + ")")
    return True


if __name__ == "__main__":
    sys.exit(0 if run() else 1)
