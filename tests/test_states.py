"""The trial and study states are defined once, in the wire format; the server's enums name the
same strings, and the groups of states split them without gaps or overlaps."""

from __future__ import annotations

from autorl.client.models import (
    FINISHED_STATES,
    OPEN_STATES,
    OUTCOME_STATES,
    STUDY_STATES,
    TRIAL_STATES,
)
from autorl.server.models import StudyState, TrialState


def test_the_server_enums_are_the_wire_states() -> None:
    assert [s.value for s in TrialState] == list(TRIAL_STATES)
    assert [s.value for s in StudyState] == list(STUDY_STATES)


def test_every_trial_state_is_open_or_finished() -> None:
    assert set(TRIAL_STATES) == OPEN_STATES | FINISHED_STATES
    assert not OPEN_STATES & FINISHED_STATES
    assert OUTCOME_STATES < FINISHED_STATES
    no_outcome = FINISHED_STATES - OUTCOME_STATES
    assert no_outcome == {"failed", "stopped"}
