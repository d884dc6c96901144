"""The wizard's words: dropdowns show words and store the settings' codes; tables fit their panels."""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

from app.jobs import JobRunner
from app.planning import MEASURE_LABELS, METHOD_LABELS, Tick
from app.scene import SceneView
from app.state import Session
from app.wizard import Wizard
from app.wizard._base import Context
from app.wizard._choices import WordDropdown
from app.wizard.identify import parameter_tables
from app.wizard.plan import SERIES_NAMES, LivePlot, budget_advice, pool_counts
from calib.cell import load_cell
from calib.identify import calibrate_cell, run_to_json
from calib.report._format import in_unit
from tests.workbench import copy_default_cell


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_word_dropdown_shows_words_and_reads_codes(server: viser.ViserServer) -> None:
    words = {"sa": "Simulated annealing", "random": "Random search"}
    dropdown = WordDropdown.add(server.gui, "Method", words, "random")
    assert dropdown.handle.options == ("Simulated annealing", "Random search")
    assert dropdown.handle.value == "Random search" and dropdown.code == "random"
    assert "Simulated annealing = sa" in dropdown.handle.hint
    dropdown.show("sa")
    assert dropdown.handle.value == "Simulated annealing" and dropdown.code == "sa"
    dropdown.show("no-such-code")  # left alone
    assert dropdown.code == "sa"
    with pytest.raises(ValueError, match="must differ"):
        WordDropdown.add(server.gui, "Bad", {"a": "same", "b": "same"}, "a")


def test_wizard_dropdowns_store_codes_in_the_settings(server: viser.ViserServer, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    session = Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")
    dropdowns: dict[str, Any] = {}
    add_dropdown = server.gui.add_dropdown

    def spy(label: str, *args: Any, **kwargs: Any) -> Any:
        dropdowns[label] = add_dropdown(label, *args, **kwargs)
        return dropdowns[label]

    monkeypatch.setattr(server.gui, "add_dropdown", spy)
    Wizard(server, Context(session=session, jobs=JobRunner(session), scene=SceneView(server, session)))
    method, measure = dropdowns["Method"], dropdowns["Measure"]
    assert "sa" not in method.options and method.value == METHOD_LABELS[session.settings("plan")["method"]].capitalize()
    method.value = "Random search"
    measure.value = MEASURE_LABELS["O1"]
    assert session.settings("plan")["method"] == "random" and session.settings("plan")["measure"] == "O1"
    dropdowns["Loss"].value = "Robust: Huber"
    dropdowns["Parameters"].value = "Base and tool frames only"
    assert session.settings("identify")["loss"] == "huber" and session.settings("model")["subset"] == "base-tool"
    session.update_settings("plan", method="detmax")  # the session's change shows as the word
    assert method.value == "DETMAX"


def test_parameter_tables_fit_the_panel(tmp_path: Path) -> None:
    """One table per unit with the unit in its header and fixed decimals; held parameters grouped by reason."""
    cell = load_cell(copy_default_cell(tmp_path))
    result = run_to_json(calibrate_cell(cell, cross_validation="never"), cell_path=str(tmp_path))
    text = parameter_tables(result["parameters"], result["held_parameters"])
    headers = re.findall(r"<thead><tr[^>]*>(.*?)</tr>", text)
    assert [re.findall(r"<th[^>]*>(.*?)</th>", h)[0] for h in headers] == ["length, mm", "angle, deg",
                                                                          "direction component, unitless"]
    assert all(re.findall(r"<th[^>]*>(.*?)</th>", h)[1:] == ["nominal", "start", "identified", "change from nominal",
                                                             "std"] for h in headers)
    assert not re.search(r">-0\.0+<", text)
    free = [p for p in result["parameters"] if p["free"]]
    rows = {cells[0]: cells[1:] for cells in (re.findall(r"<td[^>]*>(.*?)</td>", r)
                                              for r in re.findall(r"<tr>(.*?)</tr>", text))}
    assert sorted(rows) == sorted(p["name"] for p in free)
    for p in free:
        decimals = {"m": 3, "rad": 4, "1": 6}[p["unit"]]
        cells = [in_unit(p[k], p["unit"], decimals) for k in ("nominal", "start", "identified", "delta", "std")]
        assert rows[p["name"]] == [c.removeprefix("-") if set(c) <= set("-0.") else c for c in cells]  # no -0.000
    held = result["held_parameters"]
    assert len(held) == len(result["parameters"]) - len(free) > 0
    assert f"<b>Held at their start value</b> ({len(held)}; no std)" in text
    # One line per reason (the joints' rotations share one), every held name listed once.
    bullets = re.findall(r"<li>(.*?)</li>", text)
    assert len(bullets) < len(held)
    assert sorted(n for b in bullets for n in b.split(": ")[-1].split(", ")) == sorted(held)


def test_plan_step_counts_add_up_and_advise_on_the_budget() -> None:
    selection = {"measure": "O1", "iterations": 300, "stop_reason": "stopped at 300 iterations while annealing",
                 "pool": {"candidates": 200, "feasible": 197, "searched": 197},
                 "filters": [{"name": "joint limits", "removed": 0},
                             {"name": "fixed camera", "removed": 3, "reasons": {"outside the image": 3}}],
                 "trace": [{"iteration": 100, "best": 0.05}, {"iteration": 200, "best": 0.06},
                           {"iteration": 300, "best": 0.066}]}
    assert pool_counts(selection) == ("197 feasible candidates (200 in the pool; fixed camera removed 3: "
                                      "outside the image 3)")
    # Best 0.05 at iteration 100 (the last point at or before half the run, 150), 0.066 at the end: 32 % better.
    assert "still improving (32.0 % over the last half" in budget_advice(selection)
    assert "say 600 iterations" in budget_advice(selection)
    flat = {**selection, "trace": [{"iteration": 100, "best": 0.066}, {"iteration": 300, "best": 0.066}]}
    assert "a larger budget would likely buy little" in budget_advice(flat)
    assert budget_advice({**selection, "stop_reason": "frozen after 12 chains"}) == ""
    # cond is better lower: a falling best is an improvement.
    cond = {**selection, "measure": "cond",
            "trace": [{"iteration": 150, "best": 20.0}, {"iteration": 300, "best": 18.0}]}
    assert "10.0 %" in budget_advice(cond)


def test_live_plot_labels_its_axes_and_keeps_its_series_while_streaming(server: viser.ViserServer) -> None:
    handle: Any = server.gui.add_uplot((np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)),
                                  tuple({"label": n} for n in SERIES_NAMES), axes=({}, {}, {}))
    plot = LivePlot(handle)
    plot.reset("cond")
    assert handle.axes[1]["label"] == "condition number"
    for k in range(1, 4):
        plot.add(Tick(iteration=k, total=3, current=10.0 - k, best=9.0 - k, temperature=float("nan"),
                      acceptance=0.5))
    plot._push()  # the throttled push, now
    # The series keep their names (a new series list rebuilds the chart in the browser): only the
    # temperature is hidden, for a search without one.
    assert [s["label"] for s in handle.series] == list(SERIES_NAMES) and handle.series[3]["show"] is False
    assert list(handle.data[2]) == [8.0, 7.0, 6.0]


def test_a_failed_step_is_red_in_the_step_list(server: viser.ViserServer, tmp_path: Path) -> None:
    """A failed upload leaves the cell as it was (its status green) but the step's message an error: the
    step list shows it red, as the step's own light does."""
    session = Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")
    wizard = Wizard(server, Context(session=session, jobs=JobRunner(session), scene=SceneView(server, session)))
    step1 = wizard._steps[0]
    green = step1.color
    session.set_message(1, "error", "unpacking x.zip failed: the upload is not a zip file")
    assert step1.color != green and step1.hint.startswith("Problem: unpacking x.zip failed")
    session.clear_message(1)
    assert step1.color == green and step1.hint.startswith("Good: Cell ready")
