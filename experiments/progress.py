"""Live progress of an experiment: trials done per arm, best fitness so far, ETA, and what each
worker is doing. `Tracker` reads the server; `LiveView` (a terminal) and `PlainView` (CI, logs)
show what it read."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from autorl.client import Client
from autorl.client import formatting as fmt
from autorl.client.models import FINISHED_STATES, Study, Trial

from .experiment import arm_label

_MAX_WORKER_ROWS = 12


@dataclass
class ArmProgress:
    arm: str
    label: str  # HT, HP, AutoRL, PBT or PB2
    study_id: int
    name: str
    state: str
    total: int
    parallel: int
    counts: dict[str, int]
    best: float | None

    @property
    def done(self) -> int:
        return sum(self.counts.get(s, 0) for s in FINISHED_STATES)

    @property
    def active(self) -> int:
        return self.counts.get("active", 0)

    @property
    def failed(self) -> int:
        return self.counts.get("infeasible", 0) + self.counts.get("failed", 0)


@dataclass
class TrialProgress:
    arm: str
    label: str
    number: int
    worker_id: str
    step: int
    train_steps: int


@dataclass
class Snapshot:
    arms: list[ArmProgress]
    running: list[TrialProgress]
    workers: int
    elapsed_s: float
    eta_s: float | None = None
    idle_workers: list[str] = field(default_factory=list)

    @property
    def finished(self) -> bool:
        return all(a.state != "running" for a in self.arms)

    @property
    def done(self) -> int:
        return sum(a.done for a in self.arms)

    @property
    def total(self) -> int:
        return sum(a.total for a in self.arms)


class Tracker:
    """Reads the progress of the arms' studies from the server.

    Cheap enough for a big study every couple of seconds: one status call, the active trials of
    each arm, and the completed trials only when their count has changed (for the ETA).
    """

    def __init__(
        self, client: Client, studies: dict[str, Study], *, local_workers: list[str] | None = None
    ) -> None:
        self.client = client
        self.studies = studies
        self.local_workers = local_workers
        self.started = time.monotonic()
        self._completed_count: dict[str, int] = {}
        self._durations: dict[str, list[float]] = {arm: [] for arm in studies}

    def snapshot(self) -> Snapshot:
        status = self.client.status()
        by_id = {s.id: s for s in status.studies}
        arms: list[ArmProgress] = []
        running: list[TrialProgress] = []
        busy: set[str | None] = set()
        for arm, study in self.studies.items():
            st = by_id.get(study.id)
            counts = dict(st.counts) if st else dict(study.counts)
            arms.append(
                ArmProgress(
                    arm=arm,
                    label=arm_label(arm, study.population.rule),
                    study_id=study.id,
                    name=study.name,
                    state=st.state if st else study.state,
                    total=study.max_trials,
                    parallel=study.parallel_trials,
                    counts=counts,
                    best=st.best_value if st else None,
                )
            )
            self._refresh_durations(arm, study, counts.get("completed", 0))
            if counts.get("active", 0):
                for trial in self.client.iter_trials(study.id, state="active"):
                    running.append(self._trial_progress(arm, study, trial, len(running)))
                    busy.add(trial.worker_id)
        now = datetime.now(timezone.utc)
        seen = [w.id for w in status.workers if (now - _aware(w.last_seen)).total_seconds() < 120]
        if self.local_workers is not None:
            seen = list(self.local_workers)
        snap = Snapshot(
            arms=arms,
            running=running,
            workers=len(seen),
            elapsed_s=time.monotonic() - self.started,
            idle_workers=[w for w in seen if w not in busy],
        )
        snap.eta_s = self._eta(snap)
        return snap

    def _refresh_durations(self, arm: str, study: Study, completed: int) -> None:
        if self._completed_count.get(arm) == completed:
            return
        self._completed_count[arm] = completed
        self._durations[arm] = [
            t.metrics["wall_time_s"]
            for t in self.client.iter_trials(study.id, state="completed")
            if t.metrics and "wall_time_s" in t.metrics
        ]

    def _trial_progress(self, arm: str, study: Study, trial: Trial, index: int) -> TrialProgress:
        train_steps = int(study.config.get("train_steps", 0))
        step = 0
        if index < _MAX_WORKER_ROWS:  # one more request per row: only for the rows shown
            full = self.client.get_trial(trial.id)
            step = max((m.step for m in full.measurements), default=0)
        label = arm_label(arm, study.population.rule)
        return TrialProgress(arm, label, trial.number, trial.worker_id or "?", step, train_steps)

    def _eta(self, snap: Snapshot) -> float | None:
        """Remaining trial-seconds over the workers that can run at once."""
        everything = [d for ds in self._durations.values() for d in ds]
        if not everything:
            return None
        overall = statistics.fmean(everything)
        remaining, lanes = 0.0, 0
        for arm in snap.arms:
            if arm.state != "running":
                continue
            durations = self._durations[arm.arm]
            mean = statistics.fmean(durations) if durations else overall
            todo = max(arm.total - arm.done - arm.active, 0)
            remaining += todo * mean
            for t in snap.running:
                if t.arm == arm.arm:
                    done = min(t.step / t.train_steps, 1.0) if t.train_steps else 0.0
                    remaining += mean * (1.0 - done)
            lanes += min(arm.parallel, todo + arm.active)
        workers = min(max(snap.workers, 1), max(lanes, 1))
        return remaining / workers


def _aware(dt: datetime) -> datetime:
    return dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)


def render(snap: Snapshot, title: str) -> Group:
    arms = Table(title=title, title_justify="left")
    for col in ("arm", "study", "done", "active", "failed", "best fitness"):
        arms.add_column(col, justify="left" if col in ("arm", "study") else "right")
    for a in snap.arms:
        arms.add_row(
            a.label,
            a.name,
            f"{a.done}/{a.total}",
            str(a.active),
            str(a.failed),
            fmt.number(a.best),
        )
    workers = Table("worker", "trial", "progress")
    for t in snap.running[:_MAX_WORKER_ROWS]:
        # As of the trial's last learning-curve point (every eval_interval steps).
        pct = f" ({100 * t.step / t.train_steps:.0f}%)" if t.train_steps else ""
        progress = f"{t.step}/{t.train_steps} steps{pct}"
        workers.add_row(t.worker_id, f"{t.label} #{t.number}", progress)
    hidden = len(snap.running) - _MAX_WORKER_ROWS
    if hidden > 0:
        workers.add_row(f"... {hidden} more", "", "")
    for w in snap.idle_workers[: max(0, _MAX_WORKER_ROWS - len(snap.running))]:
        workers.add_row(w, "idle", "")
    footer = (
        f"{snap.done}/{snap.total} trials, {snap.workers} workers, "
        f"elapsed {fmt.duration(snap.elapsed_s)}, ETA {fmt.duration(snap.eta_s)}"
    )
    return Group(arms, workers, footer)


def plain_line(snap: Snapshot) -> str:
    arms = "  ".join(f"{a.label} {a.done}/{a.total} best {fmt.number(a.best)}" for a in snap.arms)
    return (
        f"[{fmt.duration(snap.elapsed_s)}] {arms}  | {len(snap.running)} running, "
        f"{snap.workers} workers, ETA {fmt.duration(snap.eta_s)}"
    )


class LiveView:
    """A rich table redrawn in place (a terminal)."""

    def __init__(self, console: Console, title: str) -> None:
        self.title = title
        self.live = Live(console=console, refresh_per_second=2, transient=False)

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.live.__exit__(*exc)

    def update(self, snap: Snapshot) -> None:
        self.live.update(render(snap, self.title))


class PlainView:
    """One line when a trial finishes, and at least every `every_s` seconds (CI, pipes)."""

    def __init__(self, console: Console, title: str, every_s: float = 30.0) -> None:
        self.console = console
        self.every_s = every_s
        self._last_done = -1
        self._last_time = 0.0
        console.print(title, highlight=False, soft_wrap=True)

    def __enter__(self) -> PlainView:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass

    def update(self, snap: Snapshot) -> None:
        now = time.monotonic()
        if snap.done != self._last_done or now - self._last_time >= self.every_s:
            self.console.print(plain_line(snap), highlight=False, soft_wrap=True)
            self._last_done, self._last_time = snap.done, now
