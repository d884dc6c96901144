"""The camera calibration's figures in the cell report (and the workbench's Camera step): per-image error bars
and the projection-uncertainty map, drawn from the summary the workbench saves beside camera.json.

The summary (:data:`SUMMARY_FILE`, format :data:`SUMMARY_FORMAT`, px and SI) holds what the figures need and
no image: `views` (name, status, message, rms_px, heldout_px, points), `uncertainty_map` (`u_px`, `v_px` the
grid, `values_px` rows x cols, NaN as null where the model is invalid), `hull_px` (the outline of the area
the boards covered), and the figures `rms_px`, `heldout_rms_px`, `cv_ratio`, `uncertainty_rms_px`,
`uncertainty_max_px`, `coverage`, `true_error`, `parameters`, `outliers`, `verdict`.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

SUMMARY_FILE = "camera-calibration.json"
SUMMARY_FORMAT = "robocal-camera-summary/1"


def read_camera_summary(cell_dir: str | Path) -> dict[str, Any] | None:
    """The camera calibration summary saved in a cell (SUMMARY_FILE), or None (absent, unreadable or not one)."""
    path = Path(cell_dir) / SUMMARY_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        log.warning("%s is unreadable; going without the camera calibration's figures", path)
        return None
    return data if isinstance(data, dict) and data.get("format") == SUMMARY_FORMAT else None


def camera_errors_figure(summary: dict[str, Any]) -> dict[str, Any] | None:
    """Per-image RMS reprojection error (bars), with each image's held-out RMS when cross-validated; None when no
    image was used."""
    import plotly.graph_objects as go

    from calib.report._plots import AFTER_COLOR, BEFORE_COLOR, _axis, _figure, _layout

    views = [v for v in summary.get("views", []) if v.get("rms_px") is not None]
    if not views:
        return None
    names = [v["name"] for v in views]
    fig = go.Figure(go.Bar(x=names, y=[v["rms_px"] for v in views], name="in sample", marker_color=AFTER_COLOR,
                           hovertemplate="%{x}: %{y:.4f} px<extra>in sample</extra>"))
    if any(v.get("heldout_px") is not None for v in views):
        fig.add_trace(go.Bar(x=names, y=[v.get("heldout_px") for v in views], name="held out",
                             marker_color=BEFORE_COLOR, hovertemplate="%{x}: %{y:.4f} px<extra>held out</extra>"))
    fig.update_layout(**_layout("RMS reprojection error of each image", barmode="group", bargap=0.25),
                      xaxis=_axis("image", type="category", tickangle=-45, tickfont={"size": 9}),
                      yaxis=_axis("RMS, px", rangemode="tozero"))
    return _figure(fig)


def camera_uncertainty_figure(summary: dict[str, Any]) -> dict[str, Any] | None:
    """The projection-uncertainty map (1-sigma shift of a pixel's ray, px) with the boards' area outlined; the
    colour scale saturates at twice the largest value inside that area. None without a map."""
    import numpy as np
    import plotly.graph_objects as go

    from calib.report._plots import WIDTH, _axis, _figure, _layout

    grid = summary.get("uncertainty_map")
    if not isinstance(grid, dict):
        return None
    values = np.array([[np.nan if x is None else x for x in row] for row in grid["values_px"]], dtype=float)
    hull = np.asarray(summary.get("hull_px") or [], dtype=float).reshape(-1, 2)
    inside = grid.get("inside")
    vals = values[np.asarray(inside, dtype=bool) & np.isfinite(values)] if inside is not None else values
    top = 2.0 * float(np.nanmax(vals)) if vals.size and np.isfinite(vals).any() else None
    w, h = summary["image_size_px"]
    traces: list[Any] = [go.Heatmap(x=grid["u_px"], y=grid["v_px"], z=grid["values_px"], zmin=0.0, zmax=top,
                                    colorscale="Viridis", colorbar={"title": {"text": "px"}},
                                    hovertemplate="(%{x:.0f}, %{y:.0f}) px: %{z:.4f} px<extra></extra>")]
    if len(hull):
        closed = np.vstack([hull, hull[:1]])
        traces.append(go.Scatter(x=closed[:, 0].tolist(), y=closed[:, 1].tolist(), mode="lines",
                                 line={"color": "white", "width": 2}, name="covered by the boards",
                                 hoverinfo="skip"))
    fig = go.Figure(traces)
    rms = summary.get("uncertainty_rms_px")
    height = int(60 + (WIDTH - 160) * h / w)
    fig.update_layout(**_layout(f"Projection uncertainty (1-sigma shift of a pixel's ray; RMS {rms:.4f} px)",
                                height=height),
                      xaxis=_axis("u, px", range=[-0.5, w - 0.5], constrain="domain"),
                      yaxis=_axis("v, px", range=[h - 0.5, -0.5], scaleanchor="x", constrain="domain"))
    return _figure(fig)
