"""A population study's history read as people want it: each member's parameters over its
training steps (its reward schedule) and the lineage of a member's policy.

Pure functions of `Client.population_history` and the study's trials; `autorl report`, `autorl
best` and the experiment's plots use them (the dashboard walks the same events in
server/ui/static/js/population.js).

An exploit at a member's step s_e copied a donor's checkpoint taken at the donor's step s_d: the
network the member goes on with was trained by the donor up to s_d (and, before the donor's own
exploits, by its donors), then by the member from s_e on. `lineage` walks that chain back from a
member: the segments of training its final network went through, oldest first.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from .models import PopulationEvent, Trial

__all__ = ["Segment", "lineage", "schedules"]


@dataclass(frozen=True)
class Segment:
    """Steps [start, end) of one member's training with `parameters` in effect; `end` None: to
    the end of the member's training. `network_start` is where the segment begins in the
    steps the final network was trained for (segments of donors come first)."""

    trial_id: int
    trial_number: int
    start: int
    end: int | None
    parameters: dict[str, Any]
    generation: int
    network_start: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _by_member(events: Sequence[PopulationEvent]) -> dict[int, list[PopulationEvent]]:
    out: dict[int, list[PopulationEvent]] = defaultdict(list)
    for e in sorted(events, key=lambda e: (e.step, e.id)):
        out[e.trial_id].append(e)
    return out


def _initial(trial: Trial | None, events: Sequence[PopulationEvent]) -> dict[str, Any]:
    # A member's first parameters: before its first decision, else what it trained with (a
    # member with no decision kept its trial's parameters throughout).
    if events:
        return dict(events[0].parameters_before)
    return dict(trial.parameters) if trial is not None else {}


def schedules(
    events: Sequence[PopulationEvent], trials: Sequence[Trial]
) -> dict[int, list[tuple[int, dict[str, Any]]]]:
    """Each member's (trial number) parameters over its own steps: (step, parameters in effect
    from that step on), starting at step 0, one entry per change."""
    mine = _by_member(events)
    out: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for t in sorted(trials, key=lambda t: t.number):
        evs = mine.get(t.id, [])
        points = [(0, _initial(t, evs))]
        for e in evs:
            if e.parameters != points[-1][1]:
                points.append((e.step, dict(e.parameters)))
        out[t.number] = points
    return out


def lineage(
    events: Sequence[PopulationEvent], trials: Sequence[Trial], trial_id: int
) -> list[Segment]:
    """The segments of training the network of member `trial_id` went through, oldest first.
    The last ends at the member's `train_steps` metric (None while it has none: still
    training)."""
    mine = _by_member(events)
    trials_by_id = {t.id: t for t in trials}
    pieces: list[tuple[int, int, int | None, dict[str, Any], int]] = []
    current, end, before = trial_id, None, None  # before: the copying exploit's event id
    for _ in range(len(events) + 1):  # each hop follows an earlier event: no cycle
        evs = [e for e in mine.get(current, []) if _before(e, end, before)]
        pieces[:0] = _own_segments(trials_by_id.get(current), evs, current, end)
        copied = next((e for e in reversed(evs) if e.action == "exploit"), None)
        if copied is None or copied.source_trial_id is None or copied.source_step is None:
            break
        current, end, before = copied.source_trial_id, copied.source_step, copied.id
    return _placed(pieces, trials_by_id)


def _before(e: PopulationEvent, end: int | None, copied_by: int | None) -> bool:
    """Whether decision `e` shaped a donor's network before its checkpoint at `end` was copied
    (by event `copied_by`): one at that very step counts only when it was made first."""
    if end is None:
        return True
    return e.step < end or (e.step == end and copied_by is not None and e.id < copied_by)


def _own_segments(
    trial: Trial | None, evs: list[PopulationEvent], trial_id: int, end: int | None
) -> list[tuple[int, int, int | None, dict[str, Any], int]]:
    """A member's own stretch of the network's training: from its last exploit in `evs` (or
    step 0) to `end`, split where its parameters changed."""
    last = max((i for i, e in enumerate(evs) if e.action == "exploit"), default=None)
    if last is None:
        start, params, generation, rest = 0, _initial(trial, evs), 0, evs
    else:
        e = evs[last]
        start, params, generation, rest = e.step, dict(e.parameters), e.generation, evs[last + 1 :]
    out: list[tuple[int, int, int | None, dict[str, Any], int]] = []
    for e in rest:
        if e.parameters != params:
            out.append((trial_id, start, e.step, params, generation))
            start, params, generation = e.step, dict(e.parameters), e.generation
    if end is None or end > start:  # a stretch of no steps trained nothing: left out
        out.append((trial_id, start, end, params, generation))
    return out


def _placed(
    pieces: list[tuple[int, int, int | None, dict[str, Any], int]], trials: Mapping[int, Trial]
) -> list[Segment]:
    out, at = [], 0
    for tid, start, end, params, generation in pieces:
        trial = trials.get(tid)
        if end is None and trial is not None and "train_steps" in (trial.metrics or {}):
            end = int((trial.metrics or {})["train_steps"])
        number = trial.number if trial is not None else -1
        out.append(Segment(tid, number, start, end, params, generation, at))
        at += (end - start) if end is not None else 0
    return out
