"""Run every benchmark and print its figures (each compares against a baseline measured in the same run)."""

from __future__ import annotations

import sys

from tests.bench import (
    bench_app,
    bench_camera,
    bench_camera_book,
    bench_camera_pipeline,
    bench_detect,
    bench_handeye,
    bench_identify,
    bench_image_cells,
    bench_models,
    bench_noise,
    bench_one_stage,
    bench_select,
)


def main() -> int:
    ok = True
    for bench in (bench_identify, bench_noise, bench_select, bench_app, bench_models, bench_camera, bench_camera_book,
                  bench_detect, bench_camera_pipeline, bench_handeye, bench_image_cells, bench_one_stage):
        print(f"== {bench.__name__}")
        ok &= bench.run()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
