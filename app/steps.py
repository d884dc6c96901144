"""The wizard's steps, in order, and how code refers to one: by its title (the numbers change when a step is
added; a session saved before the Camera step stored numbers of :data:`STEPS_V1`)."""

from __future__ import annotations

STEPS: tuple[str, ...] = ("Cell", "Camera", "Hand/eye", "Model", "Plan poses", "Measure", "Identify", "Verify",
                          "Compensate", "Report and export")
#: The steps before the Camera step was added: sessions saved then stored the step (and the messages' keys)
#: as a number in this list; since then they store the step's title, which survives renumbering.
STEPS_V1: tuple[str, ...] = ("Cell", "Model", "Plan poses", "Measure", "Identify", "Verify", "Report and export")


def step_number(title: str) -> int:
    """The wizard's number (1..) of the step titled `title` (refer to steps by title: the numbering changes
    when a step is added)."""
    return STEPS.index(title) + 1


def step_ref(title: str) -> str:
    """"step N (Title)", the way the panels' words point at another step."""
    return f"step {step_number(title)} ({title})"
