"""The View panel (beside the steps, always shown): the camera, what the 3-D scene draws, and the pose picker.

Camera: "Frame all" (the view the cell opened with: the robot over its measured configurations and the
poses) and "Frame robot" (the robot at the displayed pose) move every connected browser's camera; the
zoom buttons dolly the clicking browser's camera by :data:`app.framing.ZOOM_STEP`.

Layers: their defaults follow the wizard's step (:data:`STEP_LAYERS`: candidates while planning, residuals
while identifying and verifying); a switch the technician flips stays so until the step (or the cell)
changes.

Selecting a pose (from the list, the slider, a click on a measured frame in the scene, step 6's pose
list, or a click on a bar of step 6's per-pose chart, POST /api/select-pose) drives the robot to that
configuration and shows that pose's errors, and its controls: exclude it from identification (or include
it again), its weight, and Undo of the last exclusion or weight change (app.exclusions; also POST
/api/exclude-pose and /api/undo, and the chart's own button).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from viser import Icon

from app.framing import ZOOM_STEP
from app.scene import LAYERS
from app.steps import STEPS
from app.wizard._base import Context, notify
from calib.cell import MAX_WEIGHT
from calib.errors import CalibrationError
from calib.report._format import deg, mm  # the report's display formatters

if TYPE_CHECKING:
    import viser

NONE = "(none)"
LAYER_LABELS = {"nominal": "Nominal robot (ghost)", "calibrated": "Calibrated robot",
                "calibration": "Calibration poses", "verification": "Verification poses",
                "predicted": "Predicted frames", "residuals": "Residual lines",
                "candidates": "Candidates, selection", "camera": "Camera, board",
                "camera_views": "Camera calibration views", "handeye": "Hand/eye solution",
                "compensation": "Compensation targets"}
assert set(LAYER_LABELS) == set(LAYERS)
_ROBOTS = frozenset({"nominal", "calibrated"})
#: The layers on by default at each wizard step (app.steps.STEPS, by title): what that step is about.
STEP_LAYERS: dict[str, frozenset[str]] = {
    "Cell": _ROBOTS | {"calibration", "verification", "camera"},  # what it holds
    "Camera": _ROBOTS | {"camera", "camera_views"},  # the calibrated camera and every board pose it saw
    "Hand/eye": _ROBOTS | {"camera", "handeye"},  # the solved mount beside the nominal one
    "Model": _ROBOTS | {"calibration", "verification", "camera"},  # the robot and the rows its check uses
    "Plan poses": _ROBOTS | {"candidates", "camera"},  # the pool and the selection, the camera's view
    "Measure": _ROBOTS | {"candidates", "calibration", "verification", "camera"},  # selected -> measured
    "Identify": _ROBOTS | {"calibration", "residuals"},  # the fit's residuals
    "Verify": _ROBOTS | {"verification", "residuals", "predicted"},  # held-out errors
    "Compensate": _ROBOTS | {"compensation"},  # targets, and where the robot lands with and without compensation
    "Report and export": _ROBOTS | {"calibration", "verification", "residuals"},
}
assert set(STEP_LAYERS) == set(STEPS)


class ViewPanel:
    """Layer switches, the residual scale, the pose list and slider, and the selected pose's errors."""

    def __init__(self, server: viser.ViserServer, ctx: Context) -> None:
        self._server = server
        self._ctx = ctx
        self._syncing = False
        self._layers_for: tuple[int, Any] | None = None  # (step, cell directory) the layer switches were last reset for
        gui = server.gui
        with gui.add_folder("View", expand_by_default=True):
            frame = gui.add_button_group("Frame", ["All", "Robot"])
            frame.on_click(lambda e: ctx.scene.frame("all" if e.target.value == "All" else "robot"))
            zoom = gui.add_button_group("Zoom", ["In", "Out"])
            zoom.on_click(lambda e: ctx.scene.zoom(1 / ZOOM_STEP if e.target.value == "In" else ZOOM_STEP,
                                                   [e.client] if e.client is not None else None))
            self._pose = gui.add_dropdown("Pose", [NONE, *self._labels()], initial_value=NONE,
                                          hint="drive the robot to this row's configuration")
            self._slider = gui.add_slider("Pose #", min=0, max=1, step=1, initial_value=0)
            self._info = gui.add_markdown("")
            # The selected pose's exclusion (app.exclusions): saved in the cell's weight column, undoable.
            self._exclude = gui.add_button("Exclude from identification", icon=Icon.EYE_OFF, disabled=True,
                                           hint="leave the selected pose out of the fit and the verification figures "
                                                "(weight 0 in measurements.csv); identify again to see the effect")
            self._exclude.on_click(lambda e: self._guarded(e, self._toggle_exclusion))
            self._weight = gui.add_number("Weight", 1.0, min=0.0, max=MAX_WEIGHT, step=0.1, disabled=True,
                                          hint="the selected calibration pose's share of the fit (1 normal, 0 "
                                               "excluded); verification figures count every included pose alike")
            self._weight.on_update(lambda e: self._guarded(e, self._weight_changed))
            self._undo = gui.add_button("Undo", icon=Icon.ARROW_BACK_UP, disabled=True,
                                        hint="revert the last exclusion or weight change")
            self._undo.on_click(lambda e: self._guarded(e, lambda: self._undone(e)))
            scale = float(ctx.session.settings("view")["residual_scale"])
            self._scale = gui.add_slider("Residual scale", min=1.0, max=1000.0, step=1.0, initial_value=scale,
                                         hint="residual lines are drawn this many times their length")
            self._scale.on_update(lambda _: self._set_scale())
            with gui.add_folder("Layers", expand_by_default=True):
                self._boxes = {layer: gui.add_checkbox(label, ctx.scene.layers[layer])
                               for layer, label in LAYER_LABELS.items()}
            for layer, box in self._boxes.items():
                box.on_update(lambda e, layer=layer: self._toggled(layer, bool(e.target.value)))
            self._legend = gui.add_markdown("")
        self._pose.on_update(lambda _: self._picked_from_list())
        self._slider.on_update(lambda _: self._picked_from_slider())
        ctx.scene.on_pose(self.select)

    def refresh(self, topics: frozenset[str]) -> None:
        session = self._ctx.session
        if (session.step, session.cell.path) != self._layers_for:  # a new step or another cell directory
            self._layers_for = (session.step, session.cell.path)
            self.set_layers(STEP_LAYERS[STEPS[session.step - 1]])
        if not topics & {"cell", "cell-data", "result", "selection", "camera", "init"}:
            return
        labels = self._labels()
        self._syncing = True
        try:
            self._pose.options = [NONE, *labels]
            self._slider.max = max(len(labels) - 1, 1)
        finally:
            self._syncing = False
        self._legend.content = self._ctx.scene.legend()
        undo = session.exclusions()["undo"]
        self._undo.disabled = undo is None
        self._undo.label = "Undo" if undo is None else f"Undo: {undo}"
        row = self._ctx.scene.current
        if row is not None:  # the scene redraws its pose itself: the widgets follow
            self._show_in_panel(row)

    def set_layers(self, on: frozenset[str] | set[str]) -> None:
        """Switch the layers in `on` on and the others off (the switches and the scene)."""
        layers = {layer: layer in on for layer in LAYERS}
        self._syncing = True
        try:
            for layer, box in self._boxes.items():
                box.value = layers[layer]
        finally:
            self._syncing = False
        self._ctx.scene.set_layers(layers)

    def _toggled(self, layer: str, value: bool) -> None:
        if not self._syncing:
            self._ctx.scene.set_layers({layer: value})

    def _labels(self) -> list[str]:
        cell = self._ctx.session.cell
        return [self._label(cell, row) for row in range(len(cell))]

    @staticmethod
    def _label(cell: Any, row: int) -> str:
        excluded = cell.weights[row] == 0 and cell.splits[row] != "candidate"
        return f"{cell.ids[row]} ({cell.splits[row]}{', excluded' if excluded else ''})"

    def select(self, row: int) -> None:
        """Show row `row` in the scene and in the list, slider and error text."""
        if not 0 <= row < len(self._ctx.session.cell):
            return
        self._ctx.scene.show_pose(row)
        self._show_in_panel(row)

    def _show_in_panel(self, row: int) -> None:
        """The list, slider and error text for row `row`."""
        cell = self._ctx.session.cell
        if not 0 <= row < len(cell):
            return
        measured = cell.splits[row] != "candidate"
        self._syncing = True
        try:
            self._pose.value = self._label(cell, row)
            self._slider.value = row
            self._weight.value = float(cell.weights[row])
        finally:
            self._syncing = False
        self._weight.disabled = not measured
        self._exclude.disabled = not measured
        excluded = measured and cell.weights[row] == 0
        self._exclude.label = f"Include {cell.ids[row]} again" if excluded else f"Exclude {cell.ids[row]}"
        self._exclude.icon = Icon.EYE if excluded else Icon.EYE_OFF
        self._info.content = self._describe(row)

    # ------------------------------------------------------------------------------------------
    # Excluding, reweighting and undo (Session.set_weights, Session.undo).

    def _guarded(self, event: Any, action: Any) -> None:
        """Run a control's action; a refusal (CalibrationError) is a notification, never a traceback."""
        if self._syncing:
            return
        try:
            action()
        except CalibrationError as exc:
            notify(self._server, "Exclude or reweight", str(exc), level="error", client=getattr(event, "client", None))

    def _selected(self) -> int | None:
        row = self._ctx.scene.current
        return row if row is not None and 0 <= row < len(self._ctx.session.cell) else None

    def _toggle_exclusion(self) -> None:
        row = self._selected()
        if row is not None:
            cell = self._ctx.session.cell
            self._ctx.session.set_weights([cell.ids[row]], 1.0 if cell.weights[row] == 0 else 0.0)

    def _weight_changed(self) -> None:
        row = self._selected()
        if row is not None:
            self._ctx.session.set_weights([self._ctx.session.cell.ids[row]], float(self._weight.value))

    def _undone(self, event: Any) -> None:
        notify(self._server, "Undone", f"Undone: {self._ctx.session.undo()}.", client=getattr(event, "client", None))

    def _picked_from_list(self) -> None:
        if self._syncing:
            return
        value = self._pose.value
        labels = self._pose.options
        if value in labels[1:]:
            self.select(list(labels).index(value) - 1)

    def _picked_from_slider(self) -> None:
        if not self._syncing:
            self.select(int(self._slider.value))

    def _set_scale(self) -> None:
        scale = float(self._scale.value)
        self._ctx.scene.set_residual_scale(scale)
        self._ctx.session.update_settings("view", residual_scale=scale)

    def _describe(self, row: int) -> str:
        sp = self._ctx.scene.poses
        cell = self._ctx.session.cell
        joints = ", ".join(f"{np.rad2deg(q):.1f}°" if k == "revolute" else f"{1e3 * q:.1f} mm"
                           for q, k in zip(cell.q[row], cell.resolved_joint_kinds(), strict=True))
        head = f"**{cell.ids[row]}** ({cell.splits[row]}): {joints}"
        if cell.splits[row] != "candidate" and cell.weights[row] != 1:
            head += ("  \n**Excluded** from identification and the verification figures (weight 0)"
                     if cell.weights[row] == 0 else f"  \nWeight **{cell.weights[row]:g}** in the fit")
        if sp is None or not sp.measured[row]:
            return head + "  \nNot measured: the robot shows the configuration; grey point = predicted tool."
        e = sp.error[row]
        text = (f"{head}  \nError vs {sp.source}: |d| **{mm(np.linalg.norm(e[:3]))} mm** "
                f"(x {mm(e[0])}, y {mm(e[1])}, z {mm(e[2])})")
        if sp.oriented:
            text += f", |δ| **{deg(np.linalg.norm(e[3:]))}°**"
        return text

