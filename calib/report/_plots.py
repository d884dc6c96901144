"""The report's plots as plotly figures (JSON specs that the page's one embedded plotly.js draws).

Every figure has a fixed size that fits an A4 page with the report's print margins, so that the
screen page and the PDF show the same plot (a responsive plot would be laid out for the screen and
clipped in print). Display units are mm and degrees. plotly is imported only when a report is built.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from calib.report._format import MISSING, number_or_none

#: Plot width in CSS pixels: A4 (210 mm) less 2 x 12 mm print margins is 186 mm = 703 px.
WIDTH = 680
HEIGHT = 300
BEFORE_COLOR = "#c0504d"
AFTER_COLOR = "#1f77b4"
EXCLUDED_COLOR = "#bdbdbd"  # rows excluded from identification (weight 0): drawn, greyed
FONT = {"family": "Helvetica, Arial, sans-serif", "size": 11}


def _layout(title: str, *, height: int = HEIGHT, **extra: Any) -> dict[str, Any]:
    layout: dict[str, Any] = {
        "title": {"text": title, "font": {"size": 13}, "x": 0.0, "xanchor": "left"},
        "width": WIDTH, "height": height, "autosize": False, "font": FONT,
        "margin": {"l": 60, "r": 20, "t": 40, "b": 45}, "paper_bgcolor": "white", "plot_bgcolor": "white",
        "legend": {"orientation": "h", "y": 1.02, "yanchor": "bottom", "x": 1.0, "xanchor": "right"},
    }
    layout.update(extra)
    return layout


def _axis(title: str, **extra: Any) -> dict[str, Any]:
    return {"title": {"text": title}, "showline": True, "linecolor": "#444", "gridcolor": "#e5e5e5",
            "zeroline": False, "ticks": "outside", **extra}


def _figure(fig: Any) -> dict[str, Any]:
    """A plotly Figure as its JSON-able dict (validated by plotly on construction)."""
    return fig.to_plotly_json()


def _log_axis(title: str, values: Sequence[float | None]) -> dict[str, Any]:
    """A log axis whose labels read as numbers: 1-2-5 ticks over a short range, decades over a long one."""
    v = [x for x in values if x is not None and x > 0 and math.isfinite(x)]
    decades = math.log10(max(v) / min(v)) if v else 0.0
    ticks: dict[str, Any] = {"dtick": "D2", "tickformat": "~g"} if decades < 2.5 else {"exponentformat": "power"}
    return _axis(title, type="log", **ticks)


def count_axis_step(max_count: int, *, max_ticks: int = 6) -> int:
    """A whole-number tick step (1, 2, 5, 10, 20, ...) giving at most `max_ticks` ticks up to `max_count`: a
    count axis never shows 0.5 poses."""
    step = 1
    while max_count / step > max_ticks - 1:
        step = step * 5 // 2 if str(step).startswith("2") else step * 2
    return step


def _positive(values: Sequence[float | None]) -> list[float | None]:
    """Values for a log axis: non-positive and missing values become gaps."""
    return [v if v is not None and math.isfinite(v) and v > 0 else None for v in values]


def spectrum_figure(singular_values: Sequence[float], *, scaling: str, rank: int | None) -> dict[str, Any] | None:
    """Singular values of the (scaled) identification Jacobian, largest first, on a log axis."""
    import plotly.graph_objects as go

    s = [float(v) for v in singular_values if v is not None]
    if not s:
        return None
    idx = list(range(1, len(s) + 1))
    colors = [AFTER_COLOR if rank is None or i <= rank else BEFORE_COLOR for i in idx]
    fig = go.Figure(go.Scatter(x=idx, y=_positive(s), mode="lines+markers", marker={"color": colors, "size": 6},
                               line={"color": "#888", "width": 1}, name="singular value",
                               hovertemplate="sigma_%{x}: %{y:.4g}<extra></extra>"))
    fig.update_layout(**_layout(f"Singular values of the identification Jacobian ({scaling} column scaling)",
                                showlegend=False),
                      xaxis=_axis("index (largest first)", dtick=1 if len(s) <= 32 else None,
                                  range=[0.5, len(s) + 0.5]),
                      yaxis=_log_axis("singular value", s))
    return _figure(fig)


def cost_figure(cost_history: Sequence[float]) -> dict[str, Any] | None:
    """Identification cost against solver iteration (log axis)."""
    import plotly.graph_objects as go

    cost = [float(c) for c in cost_history if c is not None]
    if len(cost) < 2:
        return None
    fig = go.Figure(go.Scatter(x=list(range(len(cost))), y=_positive(cost), mode="lines+markers",
                               line={"color": AFTER_COLOR}, name="cost",
                               hovertemplate="iteration %{x}: cost %{y:.6g}<extra></extra>"))
    fig.update_layout(**_layout("Convergence of the identification (weighted least-squares cost)", height=260,
                                showlegend=False),
                      xaxis=_axis("iteration", dtick=1 if len(cost) <= 30 else None),
                      yaxis=_log_axis("cost", cost))
    return _figure(fig)


def correlation_figure(names: Sequence[str], matrix: Sequence[Sequence[float]]) -> dict[str, Any] | None:
    """Correlation matrix of the identified parameters (from their covariance)."""
    import plotly.graph_objects as go

    n = len(names)
    if n < 2 or len(matrix) != n:
        return None
    z = np.array(matrix, dtype=np.float64)
    fig = go.Figure(go.Heatmap(z=z.tolist(), x=list(names), y=list(names), zmin=-1.0, zmax=1.0,
                               colorscale="RdBu", reversescale=True, colorbar={"title": {"text": "r"}, "len": 0.8},
                               hovertemplate="%{y} / %{x}: %{z:.3f}<extra></extra>"))
    size = max(360, min(WIDTH - 60, 130 + 15 * n))
    fig.update_layout(**_layout("Correlation of the identified parameters", height=size,
                                margin={"l": 90, "r": 20, "t": 40, "b": 90}),
                      xaxis={"tickfont": {"size": 8}, "tickangle": -90},
                      yaxis={"tickfont": {"size": 8}, "autorange": "reversed"})
    return _figure(fig)


def excluded_verification_rows(result: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The verification rows a result excluded (weight 0), from its `data.weighted_rows`."""
    rows = ((result or {}).get("data") or {}).get("weighted_rows") or []
    return [r for r in rows if isinstance(r, dict) and r.get("weight") == 0 and r.get("split") == "verification"]


def per_pose_figure(before: Sequence[dict[str, Any]], after: Sequence[dict[str, Any]],
                    excluded: Sequence[dict[str, Any]] = ()) -> dict[str, Any] | None:
    """Position (mm) and orientation (deg) error of each verification pose, before and after calibration.

    `excluded`: the verification rows excluded from the figures (weight 0; the result's
    `data.weighted_rows`), drawn after the others as grey bars ("excluded") of their error under the
    identified model, which never saw them.
    """
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    if not after:
        return None
    ids = [str(r.get("id", MISSING)) for r in after]
    by_id = {str(r.get("id")): r for r in before}
    has_orientation = any(r.get("orientation_rad") is not None for r in after)
    rows = 2 if has_orientation else 1
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=0.08)
    all_pos: list[float | None] = []
    all_ori: list[float | None] = []
    series_list: list[tuple[str, str, list[str], Sequence[dict[str, Any]]]] = [
        ("before", BEFORE_COLOR, ids, [by_id.get(i, {}) for i in ids]), ("after", AFTER_COLOR, ids, list(after))]
    if excluded:
        series_list.append(("excluded", EXCLUDED_COLOR, [str(r.get("id", MISSING)) for r in excluded], excluded))
    for label, color, xs, series in series_list:
        pos = [None if r.get("position_m") is None else 1e3 * r["position_m"] for r in series]
        all_pos += pos
        name = "excluded" if label == "excluded" else f"{label} calibration"
        fig.add_trace(go.Bar(x=xs, y=_positive(pos), name=name, marker_color=color,
                             legendgroup=label, hovertemplate="%{x}: %{y:.4g} mm<extra>" + label + "</extra>"),
                      row=1, col=1)
        if has_orientation:
            ori = [None if r.get("orientation_rad") is None else math.degrees(r["orientation_rad"]) for r in series]
            all_ori += ori
            fig.add_trace(go.Bar(x=xs, y=_positive(ori), name=name, marker_color=color,
                                 legendgroup=label, showlegend=False,
                                 hovertemplate="%{x}: %{y:.4g} deg<extra>" + label + "</extra>"), row=2, col=1)
    fig.update_layout(**_layout("Error of each verification pose (log scale)", height=200 + 140 * rows,
                                barmode="group", bargap=0.25))
    fig.update_yaxes(_log_axis("|d| position, mm", all_pos), row=1, col=1)
    if has_orientation:
        fig.update_yaxes(_log_axis("|\u03b4| orientation, deg", all_ori), row=2, col=1)
    fig.update_xaxes(type="category", showline=True, linecolor="#444", tickangle=-45, tickfont={"size": 9})
    return _figure(fig)


def histogram_figure(before: Sequence[dict[str, Any]], after: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Histograms of the per-pose position error, before and after (their scales differ: two panels)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    if not after:
        return None
    fig = make_subplots(rows=1, cols=2, subplot_titles=("before calibration", "after calibration"),
                        horizontal_spacing=0.12)
    for col, color, series in ((1, BEFORE_COLOR, before), (2, AFTER_COLOR, after)):
        values = np.array([1e3 * r["position_m"] for r in series if r.get("position_m") is not None])
        # The bins are fixed here (not left to plotly) so that the tallest bar, and so the count axis, is known.
        counts, edges = np.histogram(values, bins=max(5, min(30, len(values) // 2)))
        fig.add_trace(go.Histogram(x=values.tolist(), marker_color=color, showlegend=False,
                                   xbins={"start": edges[0], "end": edges[-1], "size": edges[1] - edges[0]},
                                   hovertemplate="%{x} mm: %{y} poses<extra></extra>"), row=1, col=col)
        fig.update_yaxes(dtick=count_axis_step(int(counts.max(initial=0))), tick0=0, tickformat="d",
                         rangemode="tozero", row=1, col=col)
    fig.update_layout(**_layout("Distribution of the verification position errors |d|", height=300, bargap=0.05,
                                margin={"l": 60, "r": 20, "t": 70, "b": 45}))
    fig.update_annotations(font={"size": 11})
    fig.update_xaxes(title_text="|d|, mm", showline=True, linecolor="#444")
    fig.update_yaxes(title_text="poses", showline=True, linecolor="#444", gridcolor="#e5e5e5", row=1, col=1)
    fig.update_yaxes(showline=True, linecolor="#444", gridcolor="#e5e5e5", row=1, col=2)
    return _figure(fig)


def pose_study_figure(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Verification position error (mean and std over random subsets) against the number of calibration
    poses, as the book's Fig. 13.3.2 plots it."""
    import plotly.graph_objects as go

    pts = [(r["n_poses"], 1e3 * r["position_mean_m"], 1e3 * (r.get("position_std_m") or 0.0)) for r in rows
           if r.get("position_mean_m") is not None]
    if len(pts) < 2:
        return None
    n, mean, std = zip(*pts, strict=True)
    fig = go.Figure(go.Scatter(x=list(n), y=list(mean), mode="lines+markers", name="mean",
                               error_y={"type": "data", "array": list(std), "visible": True},
                               line={"color": AFTER_COLOR}, hovertemplate="%{x} poses: %{y:.4f} mm<extra></extra>"))
    fig.update_layout(**_layout("Verification position error against the number of calibration poses",
                                height=300, xaxis=_axis("calibration poses"),
                                yaxis=_log_axis("mean |d|, mm", list(mean))))
    return _figure(fig)


def selection_figure(trace: dict[str, list[Any]], *, measure: str) -> dict[str, Any] | None:
    """The selection's convergence: current and best measure per iteration, temperature on a second axis
    and the acceptance ratio when recorded (Figs 12.4.2-12.4.5 analogues)."""
    import plotly.graph_objects as go

    def column(name: str) -> list[float | None]:
        return [number_or_none(v) for v in trace.get(name) or []]

    current, best = column("current"), column("best")
    n = max(len(current), len(best))
    if n < 2:
        return None
    iteration = column("iteration") or [float(i) for i in range(n)]
    fig = go.Figure()
    if current:
        fig.add_trace(go.Scatter(x=iteration[:len(current)], y=current, mode="lines", name=f"current {measure}",
                                 line={"color": "#9dc3e6", "width": 1}))
    if best:
        fig.add_trace(go.Scatter(x=iteration[:len(best)], y=best, mode="lines", name=f"best {measure}",
                                 line={"color": AFTER_COLOR, "width": 2}))
    extra: dict[str, Any] = {}
    temperature, acceptance = column("temperature"), column("acceptance")
    if temperature:
        fig.add_trace(go.Scatter(x=iteration[:len(temperature)], y=temperature, mode="lines", name="temperature",
                                 yaxis="y2", line={"color": BEFORE_COLOR, "width": 1, "dash": "dot"}))
        extra["yaxis2"] = _axis("temperature", overlaying="y", side="right", showgrid=False)
    if acceptance:
        fig.add_trace(go.Scatter(x=iteration[:len(acceptance)], y=acceptance, mode="lines", name="acceptance (0 to 1)",
                                 yaxis="y3", line={"color": "#70ad47", "width": 1}))
        extra["yaxis3"] = {"overlaying": "y", "side": "right", "range": [0, 1], "visible": False}
    fig.update_layout(**_layout(f"Configuration selection: {measure} against iteration", height=300,
                                margin={"l": 60, "r": 60 if temperature else 20, "t": 60, "b": 45}),
                      xaxis=_axis("iteration"), yaxis=_axis(measure), **extra)
    return _figure(fig)
