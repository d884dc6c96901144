"""Dropdowns that show words and store codes.

The session settings keep short codes (`sa`, `cond`, `auto`, `linear`: persisted in session.json and
read by the API and the tests); the user reads the words. viser's dropdown holds strings only, so the
options are the words and :class:`WordDropdown` maps them back; the tooltip names each word's code.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import viser


def capitalized(labels: Mapping[str, str]) -> dict[str, str]:
    """Code -> word with the word's first letter in upper case (the app's labels are lower case)."""
    return {code: word[:1].upper() + word[1:] for code, word in labels.items()}


@dataclass(frozen=True)
class WordDropdown:
    """A viser dropdown whose options are `words` (code -> word) and whose value is read as a code."""

    handle: Any  # viser.GuiDropdownHandle[str]
    words: dict[str, str]

    @classmethod
    def add(cls, gui: viser.GuiApi, label: str, words: Mapping[str, str], code: str, *, hint: str = "",
            **kwargs: Any) -> WordDropdown:
        """Add the dropdown showing `words[code]`; `hint` (if any) comes first in the tooltip, then the codes."""
        if len(set(words.values())) != len(words):
            raise ValueError(f"the words of dropdown {label!r} must differ, got {list(words.values())}")
        codes = "; ".join(f"{word} = {c}" for c, word in words.items())
        initial = words.get(code, next(iter(words.values())))
        handle = gui.add_dropdown(label, list(words.values()), initial_value=initial,
                                  hint=f"{hint} (codes: {codes})" if hint else f"Codes: {codes}", **kwargs)
        return cls(handle, dict(words))

    @property
    def code(self) -> str:
        """The code of the word shown."""
        return next(c for c, word in self.words.items() if word == self.handle.value)

    def show(self, code: str) -> None:
        """Show `code`'s word (a code the dropdown does not offer is left alone)."""
        word = self.words.get(code)
        if word is not None and self.handle.value != word:
            self.handle.value = word

    def on_update(self, callback: Callable[[Any], None]) -> None:
        self.handle.on_update(callback)
