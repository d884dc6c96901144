"""The wizard's words: dropdowns show words and store the settings' codes; tables fit their panels."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import viser

from app.jobs import JobRunner
from app.planning import MEASURE_LABELS, METHOD_LABELS
from app.scene import SceneView
from app.state import Session
from app.wizard import Wizard
from app.wizard._base import Context
from app.wizard._choices import WordDropdown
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
