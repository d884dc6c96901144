"""The camera calibration report: one self-contained HTML page of a CameraRun (calib.camera._pipeline).

It shows the summary (RMS, views used, held-out RMS and the cross-validation ratio), every image's detection,
the per-image error bars, the corner residuals drawn over the image (scaled), the projection-uncertainty map
with the area the boards covered outlined, the parameters with their std and strongest correlations, the
outlier corners and, for the book's methods, each view's own result beside the bundle's. The page is rendered
from static/report/camera.html.j2 with the calibration report's stylesheet, plot helpers and embedding (plotly.js
inlined once, nothing fetched when the file is opened, every string escaped).
"""

from __future__ import annotations

import datetime
from typing import Any

import numpy as np
import numpy.typing as npt

from calib.camera._model import pixel_grid
from calib.camera._pipeline import CameraRun
from calib.camera._uncertainty import ProjectionMap, covered, projection_uncertainty
from calib.io import jsonable

TEMPLATE = "camera.html.j2"
#: A typical residual vector's arrow (the 95th percentile of their lengths), as a fraction of the image width.
ARROW_FRACTION = 0.03
#: Correlations listed (the strongest pairs of free parameters).
N_CORRELATIONS = 6


def camera_report_html(run: CameraRun, *, camera_file: str = "camera.json") -> str:
    """The report of `run` as one HTML document (UTF-8 when written).

    Args:
        run: the calibration.
        camera_file: the camera.json written, named in the report.
    """
    import plotly.offline
    from markupsafe import Markup

    from calib.report._build import STYLESHEET, _environment, _Plots, _script_json, template_dir

    plots = _Plots()
    ctx = plots.wrap(report_context(run, camera_file=camera_file))
    ctx["plotly_js"] = Markup(plotly.offline.get_plotlyjs()) if plots.count else None
    ctx["stylesheet"] = Markup((template_dir() / STYLESHEET).read_text(encoding="utf-8"))
    ctx["data_block"] = _script_json(ctx.pop("data"))
    return _environment().get_template(TEMPLATE).render(**ctx)


def report_context(run: CameraRun, *, camera_file: str = "camera.json") -> dict[str, Any]:
    """Everything the template shows; figures under keys ending in "plot" (plotly JSON specs)."""
    from calib.camera._io import CameraFile, camera_json

    cal = run.calibration
    cam = cal.camera
    free = [n for n in cal.parameter_names if n not in cal.fixed]
    parameters = [{"name": n, "value": float(v), "std": cal.std[n], "held": n in cal.fixed}
                  for n, v in zip(cal.parameter_names, cam.intrinsics(), strict=True)]
    idx = {n: i for i, n in enumerate(cal.parameter_names)}
    pairs = sorted(((float(cal.correlation[idx[a], idx[b]]), a, b) for i, a in enumerate(free) for b in free[i + 1:]),
                   key=lambda t: -abs(t[0]))
    cv = run.cross_validation
    usable = sum(d.usable for d in run.detections)
    return {
        "title": f"Camera calibration: {camera_file}",
        "generated": datetime.datetime.now(tz=datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "summary": {"camera_file": camera_file, "method": run.method, "model": cam.model,
                    "board": run.board.describe(), "size": f"{cam.image_size_px[0]} x {cam.image_size_px[1]} px",
                    "images": len(run.detections), "usable": usable, "points": sum(len(r) for r in cal.residuals_px),
                    "rms_px": cal.rms_px, "sigma_px": cal.sigma_px, "heldout_rms_px": run.heldout_rms_px,
                    "cv_ratio": None if cv is None else cv.ratio,
                    "uncertainty_rms_px": uncertainty_map(run)[0].rms_px},
        "detections": [{"name": d.name, "status": d.status, "message": d.message} for d in run.detections],
        "parameters": parameters,
        "correlations": [{"a": a, "b": b, "r": r} for r, a, b in pairs[:N_CORRELATIONS]],
        "outliers": [{"name": o.name, "index": o.index, "du": o.residual_px[0], "dv": o.residual_px[1],
                      "normalized": o.normalized} for o in run.outliers.outliers],
        "outlier_threshold": run.outliers.threshold,
        "book": [{"name": v.name, "message": v.message,
                  **({} if v.result is None else {"fx": v.result.camera.fx_px, "fy": v.result.camera.fy_px,
                                                  "cx": v.result.camera.cx_px, "cy": v.result.camera.cy_px,
                                                  "k": v.result.camera.k_per_px2, "rms_px": v.result.rms_px,
                                                  "tilt_deg": float(np.degrees(v.result.tilt_rad)),
                                                  "std": v.result.std})}
                 for v in run.book_views],
        "errors_plot": errors_figure(run),
        "residuals_plot": residual_figure(run),
        "uncertainty_plot": uncertainty_figure(run),
        "data": {"format": "robocal-camera-report/1", "camera": camera_json(CameraFile.from_calibration(cal)),
                 "views": jsonable(_views(run)), "heldout_rms_px": run.heldout_rms_px},
    }


def _views(run: CameraRun) -> list[dict[str, Any]]:
    cal = run.calibration
    held = dict(run.heldout)
    return [{"name": n, "rms_px": float(r), "heldout_px": held.get(n), "points": len(res)}
            for n, r, res in zip(cal.names, cal.view_rms_px, cal.residuals_px, strict=True)]


def errors_figure(run: CameraRun) -> dict[str, Any]:
    """Per-image RMS reprojection error (bars), with each image's held-out RMS when cross-validated."""
    import plotly.graph_objects as go

    from calib.report._plots import AFTER_COLOR, BEFORE_COLOR, _axis, _figure, _layout

    views = _views(run)
    names = [v["name"] for v in views]
    fig = go.Figure(go.Bar(x=names, y=[v["rms_px"] for v in views], name="in sample", marker_color=AFTER_COLOR,
                           hovertemplate="%{x}: %{y:.4f} px<extra>in sample</extra>"))
    if run.heldout:
        fig.add_trace(go.Bar(x=names, y=[v["heldout_px"] for v in views], name="held out", marker_color=BEFORE_COLOR,
                             hovertemplate="%{x}: %{y:.4f} px<extra>held out</extra>"))
    fig.update_layout(**_layout("RMS reprojection error of each image", barmode="group", bargap=0.25),
                      xaxis=_axis("image", type="category", tickangle=-45, tickfont={"size": 9}),
                      yaxis=_axis("RMS, px", rangemode="tozero"))
    return _figure(fig)


def _image_axes(size: tuple[int, int]) -> dict[str, Any]:
    from calib.report._plots import _axis

    w, h = size
    return {"xaxis": _axis("u, px", range=[-0.5, w - 0.5], constrain="domain"),
            "yaxis": _axis("v, px", range=[h - 0.5, -0.5], scaleanchor="x", constrain="domain")}


def residual_figure(run: CameraRun) -> dict[str, Any]:
    """Every corner with its residual vector (observed minus reprojected), scaled, over the image."""
    import plotly.graph_objects as go

    from calib.report._plots import AFTER_COLOR, BEFORE_COLOR, WIDTH, _figure, _layout

    cal = run.calibration
    obs = [d.image_points for d in run.detections if d.usable]
    q = np.concatenate(obs)
    r = np.concatenate(cal.residuals_px)
    lengths = np.linalg.norm(r, axis=1)
    longest = float(lengths.max()) if len(r) else 0.0
    typical = float(np.percentile(lengths, 95)) if len(r) else 0.0
    scale = ARROW_FRACTION * cal.camera.image_size_px[0] / typical if typical > 0 else 1.0
    tips = q + scale * r
    seg = np.full((3 * len(q), 2), np.nan)
    seg[0::3], seg[1::3] = q, tips
    w, h = cal.camera.image_size_px
    fig = go.Figure([
        go.Scatter(x=seg[:, 0].tolist(), y=seg[:, 1].tolist(), mode="lines", line={"color": BEFORE_COLOR, "width": 1},
                   name=f"residual x {scale:.3g}", hoverinfo="skip"),
        go.Scatter(x=q[:, 0].tolist(), y=q[:, 1].tolist(), mode="markers", marker={"color": AFTER_COLOR, "size": 3},
                   name="detected corner", customdata=lengths.tolist(),
                   hovertemplate="(%{x:.1f}, %{y:.1f}) px: residual %{customdata:.4f} px<extra></extra>")])
    height = int(60 + (WIDTH - 80) * h / w)
    fig.update_layout(**_layout(f"Corner residuals over the image (arrows scaled x {scale:.3g}; longest "
                                f"{longest:.3f} px)", height=height), **_image_axes((w, h)))
    return _figure(fig)


def uncertainty_map(run: CameraRun) -> tuple[ProjectionMap, npt.NDArray[np.bool_]]:
    """The calibration's projection uncertainty, its camera frame aligned over the area the boards covered, and
    the grid's mask of that area."""
    inside = covered([d.image_points for d in run.detections if d.usable],
                     pixel_grid(run.calibration.camera.image_size_px))
    return projection_uncertainty(run.calibration, region=inside if inside.sum() >= 3 else None), inside


def uncertainty_figure(run: CameraRun) -> dict[str, Any]:
    """The projection-uncertainty map (1-sigma, px) with the convex hull of the observed corners outlined."""
    import cv2
    import plotly.graph_objects as go

    from calib.report._plots import WIDTH, _figure, _layout

    cal = run.calibration
    m, inside = uncertainty_map(run)
    obs = [d.image_points for d in run.detections if d.usable]
    hull = cv2.convexHull(np.concatenate(obs).astype(np.float32)).reshape(-1, 2).astype(np.float64)
    hull = np.vstack([hull, hull[:1]])
    vals = m.values_px[inside & np.isfinite(m.values_px)]
    top = float(np.max(vals)) * 2.0 if vals.size else None  # colour scale for the covered area; beyond it saturates
    w, h = cal.camera.image_size_px
    fig = go.Figure([
        go.Heatmap(x=m.pixels[0, :, 0].tolist(), y=m.pixels[:, 0, 1].tolist(), z=m.values_px.tolist(), zmin=0.0,
                   zmax=top, colorscale="Viridis", colorbar={"title": {"text": "px"}},
                   hovertemplate="(%{x:.0f}, %{y:.0f}) px: %{z:.4f} px<extra></extra>"),
        go.Scatter(x=hull[:, 0].tolist(), y=hull[:, 1].tolist(), mode="lines", line={"color": "white", "width": 2},
                   name="covered by the boards", hoverinfo="skip")])
    height = int(60 + (WIDTH - 160) * h / w)
    fig.update_layout(**_layout(f"Projection uncertainty (1-sigma shift of a pixel's ray; RMS {m.rms_px:.4f} px)",
                                height=height), **_image_axes((w, h)))
    return _figure(fig)
