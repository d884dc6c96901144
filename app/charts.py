"""Charts for the workbench's panels: report figures re-laid out for the panel's width, and step 6's
per-pose error chart that selects a pose when a bar is clicked.

viser's plotly element sends no clicks back to Python, so with the HTTP API running the Verify step shows
the per-pose chart in an `<iframe>` of the API's own page instead (:data:`PER_POSE_PAGE`, served at
`GET /chart/per-pose`, app/api.py). The page draws the figure that `GET /api/per-pose` returns
(:meth:`PerPoseFeed.payload`), polls it about once a second, and posts a clicked bar's pose id to
`POST /api/select-pose`, which drives the robot there for every browser exactly as the pose list does.
Both the panel's fallback chart and the page draw :func:`per_pose_chart`: one figure, one source.
"""

from __future__ import annotations

import hashlib
import json
import threading
from typing import TYPE_CHECKING, Any

from calib.io import jsonable
from calib.report._plots import excluded_verification_rows, per_pose_figure

if TYPE_CHECKING:
    from app.state import Session

PER_POSE_TITLE = "Error of each verification pose"
PER_POSE_HEIGHT = 300  # px; the page's iframe is a little taller (app/wizard/verify.py)
SELECTED_FILL = "rgba(250, 176, 5, 0.30)"  # the selected pose's column, behind its bars


def figure(spec: dict[str, Any] | None, *, title: str = "", height: int = 260) -> Any | None:
    """A report figure (calib.report's plotly specs, sized for A4) re-laid out for the GUI panel's width,
    with a title short enough for it; None for no figure."""
    import plotly.graph_objects as go

    if spec is None:
        return None
    fig = go.Figure(spec)
    fig.update_layout(width=None, height=height, autosize=True, font={"size": 10},
                      margin={"l": 48, "r": 12, "t": 58, "b": 36},
                      title={"text": title, "font": {"size": 12}, "x": 0.01, "xanchor": "left", "y": 0.98,
                             "yanchor": "top"},
                      legend={"font": {"size": 9}, "orientation": "h", "x": 0.0, "xanchor": "left", "y": 1.01,
                              "yanchor": "bottom"})
    return fig


def per_pose_chart(before: list[dict[str, Any]], after: list[dict[str, Any]],
                   excluded: list[dict[str, Any]] | None = None, *, height: int = PER_POSE_HEIGHT) -> Any | None:
    """The report's per-pose figure (calib.report._plots.per_pose_figure, `excluded` verification rows in
    grey after the others) for the panel, or None without verification rows. Hovering (and clicking)
    anywhere in a pose's column picks that pose, so that the short bars of a good calibration are as easy
    to click as the tall ones."""
    fig = figure(per_pose_figure(before, after, excluded or []), title=PER_POSE_TITLE, height=height)
    return None if fig is None else fig.update_layout(hovermode="x")


def selected_shapes(ids: list[str], selected: str | None) -> list[dict[str, Any]]:
    """A translucent band behind the selected pose's bars (none when it is not on the chart). On a category
    axis shape coordinates are category indices, so pose k's column is k - 0.5 .. k + 0.5."""
    if selected not in ids:
        return []
    k = ids.index(selected)
    return [{"type": "rect", "xref": "x", "yref": "paper", "x0": k - 0.5, "x1": k + 0.5, "y0": 0, "y1": 1,
             "layer": "below", "fillcolor": SELECTED_FILL, "line": {"width": 0}}]


def strict_json(obj: Any) -> str:
    """JSON text without NaN or Infinity tokens (they become null), numpy values included."""
    from plotly.utils import PlotlyJSONEncoder

    return json.dumps(jsonable(obj), cls=PlotlyJSONEncoder, allow_nan=False, separators=(",", ":"))


class PerPoseFeed:
    """What `GET /api/per-pose` returns; the figure is built once per identification result."""

    def __init__(self, session: Session) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._result: Any = None  # the result the cache was built from (held, so its identity is stable)
        self._built = False
        self._ids: list[str] = []
        self._figure: dict[str, Any] | None = None
        self._message: str | None = "No verification yet."

    def _build(self, result: dict[str, Any] | None) -> None:
        ver = (result or {}).get("verification") or {}
        per_pose = ver.get("per_pose") or {}
        after = [r for r in per_pose.get("after") or [] if isinstance(r, dict)]
        before = [r for r in per_pose.get("before") or [] if isinstance(r, dict)]
        excluded = excluded_verification_rows(result)
        fig = per_pose_chart(before, after, excluded) if result is not None and ver.get("n") else None
        self._ids = [str(r.get("id")) for r in after + excluded] if fig is not None else []
        # Through strict JSON once: NaN and numpy values leave here, and the payload is plain data.
        self._figure = None if fig is None else json.loads(strict_json(fig.to_plotly_json()))
        self._message = ("No verification yet." if result is None else
                         None if fig is not None else "No verification rows in this cell.")
        self._result, self._built = result, True

    def payload(self, selected_row: int | None, *, since: str | None = None) -> dict[str, Any]:
        """The chart's state as JSON-ready data.

        Args:
            selected_row: the row the 3-D view shows (app.scene.SceneView.current), or None.
            since: the `revision` the caller already draws; when it is current the figure is left out.

        Returns:
            `version` (the session's), `revision` (changes with the figure, the selection, its weight or
            the stale flag), `ids` (the chart's pose ids, in order: the verification rows, then the excluded
            ones), `selected` (the shown row's id, any split, or None), `selected_weight` (its weight; None
            for a candidate or no row), `stale` (the measurements or the excluded rows changed since the
            identification), `message` (why there is
            no chart, or None) and `figure` (plotly's {data, layout} with the selected pose shaded, or
            None; also None with `unchanged: true` when `since` is the current revision).
        """
        session = self._session
        version = session.version
        result = session.result
        stale = bool(session.result_stale) and result is not None
        cell = session.cell
        row = selected_row if selected_row is not None and 0 <= selected_row < len(cell) else None
        selected = None if row is None else cell.ids[row]
        # The shown row's weight, for the page's exclude button (None for a candidate: nothing to weigh).
        weight = None if row is None or cell.splits[row] == "candidate" else float(cell.weights[row])
        with self._lock:
            if not self._built or result is not self._result:
                self._build(result)
            ids, base, message = list(self._ids), self._figure, self._message
        fig = None if base is None else {"data": base["data"],
                                         "layout": {**base["layout"], "shapes": selected_shapes(ids, selected)}}
        digest = hashlib.sha1(strict_json([fig, selected, weight, stale, message]).encode(), usedforsecurity=False)
        revision = digest.hexdigest()[:16]
        unchanged = since is not None and since == revision
        return {"version": version, "revision": revision, "ids": ids, "selected": selected,
                "selected_weight": weight, "stale": stale, "message": message, "unchanged": unchanged,
                "figure": None if unchanged else fig}


#: The clickable per-pose chart, served at GET /chart/per-pose and shown in step 6's iframe. It forwards
#: the `?token=` of its own URL on every request (the API may require it), loads plotly.js from the API
#: (GET /static/plotly.min.js, plotly's own copy), redraws only when the revision changes, posts a
#: click's pose id, and offers the selected pose's exclude (or include) button (POST /api/exclude-pose).
PER_POSE_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>Error of each verification pose</title>
<style>
  html, body { margin: 0; height: 100%; overflow: hidden; background: #fff;
               font: 13px/1.4 Helvetica, Arial, sans-serif; color: #212529; }
  #chart { width: 100%; cursor: pointer; }
  #bar { display: flex; gap: 8px; align-items: center; padding: 0 8px; font-size: 11px; }
  #note { color: #e8890c; }
  #toggle { flex: none; white-space: nowrap; font: inherit; padding: 1px 6px; cursor: pointer; }
  #message { padding: 12px 8px; color: #495057; }
</style>
</head>
<body>
<div id="message">Loading the chart&hellip;</div>
<div id="chart" hidden></div>
<div id="bar"><button id="toggle" type="button" hidden></button><span id="note"></span></div>
<script>
"use strict";
const token = new URLSearchParams(location.search).get("token");
const withToken = (path, extra) => {
  const q = new URLSearchParams(extra || {});
  if (token) q.set("token", token);
  const s = q.toString();
  return s ? path + "?" + s : path;
};
const chart = document.getElementById("chart");
const message = document.getElementById("message");
const note = document.getElementById("note");
const bar = document.getElementById("bar");
const toggle = document.getElementById("toggle");
let revision = null;
let shown = {id: null, weight: null};  // the selected pose and its weight (null: nothing to exclude)
let bound = false;
let selecting = false;

function say(text) { message.textContent = text; message.hidden = false; chart.hidden = true; }

function draw(data) {
  note.textContent = data.stale ? "The measurements or the excluded rows changed since this identification: "
                                  + "identify again (the Identify step)." : "";
  shown = {id: data.selected, weight: data.selected_weight};
  toggle.hidden = shown.weight === null || shown.weight === undefined;
  toggle.textContent = shown.weight === 0 ? "Include " + shown.id + " again" : "Exclude " + shown.id;
  toggle.title = shown.weight === 0 ? "bring this pose back into identification and the figures"
                                    : "leave this pose out of identification and the figures (weight 0)";
  if (!data.figure) { say(data.message || "No chart."); Plotly.purge(chart); bound = false; return; }
  message.hidden = true;
  chart.hidden = false;
  const height = Math.max(window.innerHeight - bar.offsetHeight, 120);  // the button and note go below
  chart.style.height = height + "px";
  const layout = Object.assign({}, data.figure.layout, {height: height, autosize: true});
  Plotly.react(chart, data.figure.data, layout, {displayModeBar: false, responsive: true});
  if (!bound) {
    chart.on("plotly_click", (event) => {
      const point = event && event.points && event.points[0];
      if (point) select(String(point.x));
    });
    bound = true;
  }
}

async function poll() {
  try {
    const r = await fetch(withToken("/api/per-pose", revision ? {since: revision} : {}), {cache: "no-store"});
    if (!r.ok) { say((await r.json()).detail || ("HTTP " + r.status)); revision = null; return; }
    const data = await r.json();
    if (!data.unchanged) { draw(data); }
    revision = data.revision;
  } catch (err) {
    say("The workbench is not reachable (" + err + ").");
    revision = null;
  }
}

async function select(id) {
  if (selecting) return;
  selecting = true;
  try {
    const r = await fetch(withToken("/api/select-pose"), {method: "POST", headers: {"Content-Type": "application/json"},
                                                          body: JSON.stringify({id: id})});
    if (!r.ok) { note.textContent = (await r.json()).detail || ("HTTP " + r.status); }
  } catch (err) {
    note.textContent = "The workbench is not reachable (" + err + ").";
  } finally {
    selecting = false;
  }
  await poll();
}

async function post(path, body) {
  try {
    const r = await fetch(withToken(path), {method: "POST", headers: {"Content-Type": "application/json"},
                                            body: JSON.stringify(body)});
    if (!r.ok) { note.textContent = (await r.json()).detail || ("HTTP " + r.status); return false; }
    return true;
  } catch (err) {
    note.textContent = "The workbench is not reachable (" + err + ").";
    return false;
  }
}

toggle.addEventListener("click", async () => {
  if (shown.id === null || shown.weight === null) return;
  toggle.disabled = true;
  const ok = await post("/api/exclude-pose", {ids: [shown.id], weight: shown.weight === 0 ? 1 : 0});
  toggle.disabled = false;
  if (ok) { revision = null; await poll(); }
});

async function loop() {
  if (!document.hidden) await poll();
  setTimeout(loop, 1000);
}

const script = document.createElement("script");
script.src = withToken("/static/plotly.min.js", {v: "__PLOTLY_VERSION__"});
script.onload = loop;
script.onerror = () => say("plotly.js could not be loaded from the workbench.");
document.head.appendChild(script);
</script>
</body>
</html>
"""
