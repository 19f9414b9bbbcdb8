"""ORM rows to wire models (autorl.client.models): the only place that builds them, so no ORM
object leaves the store. Pure: no queries (the store fetches what these need first)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import ValidationError

from autorl.client import models as wire
from autorl.client import study_file as sf

from .designers.space import (
    CategoricalParam,
    FloatParam,
    IntParam,
    Parameter,
    SearchSpace,
)
from .errors import InvalidArgumentError
from .models import Checkpoint, Study, StudyState, Trial, TrialState, Worker
from .transitions import Extended

ACTIVE = TrialState.ACTIVE.value


def search_space(specs: Sequence[dict[str, Any] | wire.ParameterSpec]) -> SearchSpace:
    """Raises InvalidArgumentError for a stored definition that today's rules refuse."""
    params: list[Parameter] = []
    for raw in specs:
        try:
            p = (
                raw
                if isinstance(raw, wire.ParameterSpec)
                else wire.ParameterSpec.model_validate(raw)
            )
        except ValidationError as exc:
            raise InvalidArgumentError(
                f"the stored search space is unreadable ({exc.error_count()} errors, first: "
                f"{exc.errors()[0]['msg']}); delete the study or fix its row"
            ) from exc
        if p.type == "categorical":
            params.append(CategoricalParam(p.name, tuple(p.values or ())))
        elif p.type == "int":
            params.append(IntParam(p.name, int(p.min or 0), int(p.max or 0), p.scale))
        else:
            params.append(FloatParam(p.name, float(p.min or 0), float(p.max or 0), p.scale))
    return SearchSpace(tuple(params))


def lease_out(
    held: Extended,
    *,
    lease_seconds: float,
    early_stop: bool = False,
    decision: wire.PopulationDecision | None = None,
) -> wire.Lease:
    """The answer to a heartbeat or a curve point of the trial `held` (whose lease was just
    extended, so it is active)."""
    stop = held.study_state != StudyState.RUNNING.value
    reason = "study_stopped" if stop else "early_stopped" if early_stop else None
    return wire.Lease(
        should_stop=stop or early_stop,
        stop_reason=reason,  # type: ignore[arg-type]
        lease_expires_at=held.lease_expires_at,
        lease_seconds=lease_seconds,
        decision=decision,
    )


def worker_out(
    w: Worker, counts: tuple[int, int], failed: Trial | None, running: dict[int, int]
) -> wire.WorkerSummary:
    error = None
    if failed is not None:
        error = wire.WorkerError(
            trial_id=failed.id,
            study_id=failed.study_id,
            state=failed.state,  # type: ignore[arg-type]
            reason=failed.reason,
            at=failed.completed_at,
        )
    return wire.WorkerSummary(
        id=w.id,
        first_seen=w.first_seen,
        last_seen=w.last_seen,
        trial_id=w.trial_id,
        study_id=running.get(w.trial_id) if w.trial_id is not None else None,
        completed_total=counts[0],
        completed_last_hour=counts[1],
        last_error=error,
    )


def study_out(study: Study, *, counts: dict[str, int], best: wire.Trial | None) -> wire.Study:
    return wire.Study(
        id=study.id,
        state=study.state,  # type: ignore[arg-type]
        **definition(study),
        counts=counts,
        best_trial=best,
        created_at=study.created_at,
    )


def definition(study: Study) -> dict[str, Any]:
    """The stored study as the fields of its definition (wire.StudySpec's)."""
    return {
        "name": study.name,
        "goal": study.goal,
        "metric": study.metric,
        "algorithm": study.algorithm,
        "parameters": [stored_parameter(p) for p in study.parameters],
        "max_trials": study.max_trials,
        "parallel_trials": study.parallel_trials,
        "seed": study.seed,
        "config": study.config,
        "executor": study.executor,
        "early_stopping": wire.EarlyStopping.model_validate(study.early_stopping or {}),
        "population": wire.Population.model_validate(study.population or {}),
        "requires": list(study.requires or []),
    }


def study_columns(spec: wire.StudySpec) -> dict[str, Any]:
    """A definition as the columns of its row (the reverse of `definition`)."""
    return {
        "name": spec.name,
        "goal": spec.goal,
        "metric": spec.metric,
        "algorithm": spec.algorithm,
        "parameters": [p.model_dump(exclude_none=True) for p in spec.parameters],
        "max_trials": spec.max_trials,
        "parallel_trials": spec.parallel_trials,
        "seed": spec.seed,
        "config": spec.config,
        "executor": spec.executor,
        "early_stopping": early_stopping_column(spec.early_stopping),
        "population": None
        if spec.population.rule == "none"
        else spec.population.model_dump(exclude_none=True),
        "requires": list(spec.requires) or None,
    }


def trial_out(
    t: Trial,
    *,
    artifact: str | None,
    lease_seconds: float,
    curve: Sequence[Any] = (),
    checkpoint: wire.CheckpointInfo | None = None,
) -> wire.Trial:
    """`artifact`: the stored policy's SHA-256, None if there is none; `lease_seconds`: the
    store's lease length (shown while the trial is active); `curve`: the learning curve's
    (step, metrics, created_at) rows (queries.curve), when the answer includes it;
    `checkpoint`: its latest (queries.checkpoints)."""
    return wire.Trial(
        id=t.id,
        study_id=t.study_id,
        **_trial_fields(t, artifact),
        lease_seconds=lease_seconds if t.state == ACTIVE else None,
        checkpoint=checkpoint,
        measurements=[
            wire.Measurement(step=step, metrics=metrics, created_at=at)
            for step, metrics, at in curve
        ],
    )


def checkpoint_out(c: Checkpoint | Any) -> wire.CheckpointInfo:
    """A checkpoint row (or a row of queries.checkpoints, without the bytes)."""
    return wire.CheckpointInfo(
        trial_id=c.trial_id,
        step=c.step,
        size=c.size,
        sha256=c.sha256,
        attempt=c.attempt,
        worker_id=c.worker_id,
        source_trial_id=c.source_trial_id,
        created_at=c.created_at,
    )


def _trial_fields(t: Trial, artifact: str | None) -> dict[str, Any]:
    """What the wire shows of a trial and a study file holds of it alike."""
    return {
        "number": t.number,
        "state": t.state,
        "parameters": t.parameters,
        "is_seed": t.is_seed,
        "worker_id": t.worker_id,
        "attempt": t.attempt,
        "lease_expires_at": t.lease_expires_at,
        "metrics": t.metrics,
        "value": t.value,
        "infeasible_reason": t.reason if t.state == TrialState.INFEASIBLE.value else None,
        "failure_reason": t.reason if t.state == TrialState.FAILED.value else None,
        "has_artifact": artifact is not None,
        "artifact_sha256": artifact,
        "created_at": t.created_at,
        "started_at": t.started_at,
        "completed_at": t.completed_at,
        "reused_from": t.reused_from,
        "waiting_for": t.waiting_for if t.state == TrialState.QUEUED.value else None,
    }


def stored_parameter(raw: dict[str, Any]) -> wire.ParameterSpec:
    """A stored parameter as the wire has it. One that today's rules refuse (a row from an
    older server, or written by hand) is served as it is, not as a 500: the clients treat what
    they cannot read as untrusted input and skip the study with a message."""
    try:
        return wire.ParameterSpec.model_validate(raw)
    except ValidationError:
        return wire.ParameterSpec.model_construct(**raw)


def early_stopping_column(spec: wire.EarlyStopping) -> dict[str, Any] | None:
    return None if spec.rule == "none" else spec.model_dump(exclude_none=True)


# --- the study file (client/study_file.py): built without validation, so that a row today's
# rules refuse is still exported (and named, by line, when a server is asked to import it)


def study_record(study: Study) -> sf.StudyRecord:
    return sf.StudyRecord.model_construct(
        **definition(study), state=study.state, created_at=study.created_at
    )


def trial_record(
    t: Trial, *, artifact: str | None, refs: Mapping[int, sf.TrialRef]
) -> sf.TrialRecord:
    """The trial as its wire form shows it (trial_out), less ids and curve, plus expirations
    and fingerprint; `artifact`: its policy's SHA-256, None if it has none; `refs`: the trials
    it names (reused_from, waiting_for), by id (one that is gone: none)."""
    fields = _trial_fields(t, artifact)
    for name in ("reused_from", "waiting_for"):
        fields[name] = None if fields[name] is None else refs.get(fields[name])
    return sf.TrialRecord.model_construct(
        **fields, expirations=t.expirations, fingerprint=t.fingerprint
    )


def measurement_record(number: int, step: int, metrics: Any, at: Any) -> sf.MeasurementRecord:
    return sf.MeasurementRecord.model_construct(
        trial=number, step=step, metrics=metrics, created_at=at
    )
