"""The shared transition-coverage harness: which (state, input, next state) entries of
:data:`token_protocol._state.TRANSITIONS` a set of scenes and stimuli reaches."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from token_protocol import core
from token_protocol._state import TRANSITIONS, Event, State, StateError

Entry = tuple[State, Event, State]
TABLE: frozenset[Entry] = frozenset((s, e, d) for (s, e), ds in TRANSITIONS.items() for d in ds)
"""Every entry of the table."""


def reached(
    scenes: Iterable[Callable[[], Any]], stimuli: Iterable[Callable[[Any], object]]
) -> set[Entry]:
    """Entries reached by applying every stimulus to a fresh copy of every scene (only the
    stimulus is recorded); a transition outside the table still fails at once."""
    seen: set[Entry] = set()
    recording = [False]
    original = core.check

    def record(src: State, event: Event, dst: State) -> None:
        original(src, event, dst)
        if recording[0]:
            seen.add((src, event, dst))

    core.check = record  # type: ignore[assignment]
    try:
        stims = list(stimuli)
        for scene in scenes:
            for stim in stims:
                subject = scene()
                recording[0] = True
                try:
                    stim(subject)
                except StateError:
                    pass  # usage errors (release while not using, ...) change nothing
                finally:
                    recording[0] = False
    finally:
        core.check = original  # type: ignore[assignment]
    return seen


def missing(seen: set[Entry]) -> list[tuple[str, str, str]]:
    """Table entries not in ``seen``, readable."""
    return sorted((s.value, e.value, d.value) for s, e, d in TABLE - seen)
