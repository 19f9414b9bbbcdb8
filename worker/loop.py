"""The worker process: lease -> train -> evaluate -> complete, forever (or until told to stop).

The training thread never does I/O: a companion thread heartbeats the lease, posts the learning
curve, and raises flags that the training hooks read (the server said stop, the lease was lost,
the process was asked to shut down).
"""

from __future__ import annotations

import logging
import queue
import random
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from types import FrameType
from typing import Any

from autorl.client import Client, Conflict, NotFound, ServerUnavailable
from autorl.client.models import Lease, Study, Trial, Work

from .outbox import Outbox, Result, default_outbox_dir
from .studies import EXECUTOR, trial_seed
from .tasks import Diverged, InvalidConfig

log = logging.getLogger("autorl.worker")


class Interrupted(Exception):
    """Raised from the training hooks to abandon a run (shutdown, or the lease was lost)."""


def default_worker_id() -> str:
    return f"{socket.gethostname()}-{uuid.uuid4().hex[:6]}"


@dataclass
class WorkerOptions:
    worker_id: str
    device: str = "auto"
    max_trials: int | None = None
    exit_when_idle: bool = False
    outbox: Path | None = None
    torch_threads: int | None = 1
    poll_min_s: float = 1.0
    poll_max_s: float = 30.0


class _Follower(threading.Thread):
    """Heartbeats one trial's lease and posts its measurements, off the training thread."""

    def __init__(self, client: Client, trial: Trial, worker_id: str, shutdown: threading.Event):
        super().__init__(name=f"follow-trial-{trial.id}", daemon=True)
        self.client, self.trial, self.worker_id = client, trial, worker_id
        self.shutdown = shutdown
        self.measurements: queue.Queue[tuple[int, dict[str, float]]] = queue.Queue()
        self.done = threading.Event()
        self.should_stop = threading.Event()  # the server asked the trial to stop
        self.lost = threading.Event()  # the lease passed to another worker
        self.steps = 0
        self.interval = _heartbeat_interval(trial.lease_expires_at)

    def run(self) -> None:
        last_beat, last_log, last_steps = time.monotonic(), time.monotonic(), 0
        while not self.done.is_set() and not self.lost.is_set():
            try:
                step, metrics = self.measurements.get(timeout=0.5)
                self._post(
                    self.client.add_measurement, self.trial.id, self.worker_id, step, metrics
                )
                last_beat = time.monotonic()
                log.info("trial %d: step %d %s", self.trial.id, step, _fmt(metrics))
            except queue.Empty:
                pass
            now = time.monotonic()
            if now - last_beat >= self.interval:
                self._post(self.client.heartbeat, self.trial.id, self.worker_id)
                last_beat = now
            if now - last_log >= 30:
                rate = (self.steps - last_steps) / (now - last_log)
                log.info("trial %d: step %d, %.0f steps/s", self.trial.id, self.steps, rate)
                last_log, last_steps = now, self.steps

    def _post(self, call: Callable[..., Lease], *args: Any) -> None:
        try:
            lease = call(*args)
        except Conflict as exc:
            log.warning("trial %d: %s", self.trial.id, exc)
            self.lost.set()
            return
        except (ServerUnavailable, NotFound) as exc:
            log.warning(
                "trial %d: cannot reach the server (%s); training goes on", self.trial.id, exc
            )
            return
        if lease.should_stop and not self.should_stop.is_set():
            log.info("trial %d: the server asked to stop", self.trial.id)
            self.should_stop.set()
        self.interval = _heartbeat_interval(lease.lease_expires_at)

    # --- the training hooks (called on the training thread: flags only, no I/O) ---------------

    def on_step(self, num_timesteps: int) -> bool:
        self.steps = num_timesteps
        if self.shutdown.is_set() or self.lost.is_set():
            raise Interrupted("shutdown" if self.shutdown.is_set() else "lease lost")
        return not self.should_stop.is_set()

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        self.measurements.put((num_timesteps, metrics))


def _heartbeat_interval(expires: datetime | None) -> float:
    if expires is None:
        return 10.0
    remaining = (expires - datetime.now(timezone.utc)).total_seconds()
    return min(30.0, max(0.5, remaining / 4))


def _fmt(metrics: dict[str, float]) -> str:
    keys = [k for k in ("fitness", "task_objective_mean", "standard_return_mean") if k in metrics]
    return " ".join(f"{k}={metrics[k]:.4g}" for k in keys)


class Worker:
    def __init__(self, client: Client, options: WorkerOptions) -> None:
        self.client = client
        self.opts = options
        self.outbox = Outbox(options.outbox or default_outbox_dir())
        self.shutdown = threading.Event()
        self.trials_done = 0

    def install_signal_handlers(self) -> None:
        def handler(signum: int, _frame: FrameType | None) -> None:
            if self.shutdown.is_set():
                raise KeyboardInterrupt  # a second signal: leave now
            log.info("signal %d: finishing up (the current trial goes back to the queue)", signum)
            self.shutdown.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def run(self) -> int:
        log.info("worker %s polling %s", self.opts.worker_id, self.client.url)
        idle = 0
        while not self.shutdown.is_set():
            if self.opts.max_trials is not None and self.trials_done >= self.opts.max_trials:
                break
            try:
                self.outbox.deliver(self.client)
                work = self.client.work(self.opts.worker_id, [EXECUTOR])
            except ServerUnavailable as exc:
                log.warning("server unavailable (%s)", exc)
                work = None
                idle = max(idle, 1)
            if work is None:
                if self.opts.exit_when_idle and self._finished():
                    log.info("no work left: exiting")
                    break
                idle += 1
                self._sleep(idle)
                continue
            idle = 0
            self.run_trial(work)
        self._drain_outbox()
        return 0

    def run_trial(self, work: Work) -> None:
        trial, study = work.trial, work.study
        log.info(
            "trial %d (study %r #%d, attempt %d): %s",
            trial.id,
            study.name,
            trial.number,
            trial.attempt,
            trial.parameters,
        )
        follower = _Follower(self.client, trial, self.opts.worker_id, self.shutdown)
        follower.start()
        result, artifact = None, None
        try:
            result, artifact = self._train(trial, study, follower)
        except Interrupted as exc:
            if follower.lost.is_set():
                log.warning("trial %d abandoned: its lease was lost", trial.id)
            else:
                log.info("trial %d interrupted (%s): giving it back", trial.id, exc)
                self._release(trial)
        finally:
            follower.done.set()
            follower.join(timeout=10)
        if result is not None and not follower.lost.is_set():
            self.outbox.put(result, artifact)  # on disk first: the server may be down right now
            try:
                self.outbox.deliver(self.client)
            except ServerUnavailable as exc:
                log.warning(
                    "result of trial %d kept on disk until the server is back (%s)", trial.id, exc
                )
            self.trials_done += 1

    def _train(
        self, trial: Trial, study: Study, follower: _Follower
    ) -> tuple[Result, bytes | None]:
        from .training import train  # torch is imported only when there is work

        wid = self.opts.worker_id
        try:
            out = train(
                study.config,
                trial.parameters,
                seed=trial_seed(study.seed, trial.number),
                hooks=follower,
                device=self.opts.device,
                torch_threads=self.opts.torch_threads,
            )
        except InvalidConfig as exc:
            log.error("trial %d is infeasible: invalid config: %s", trial.id, exc)
            return Result(trial.id, wid, infeasible_reason=f"invalid config: {exc}"), None
        except Diverged as exc:
            log.warning("trial %d diverged: %s", trial.id, exc)
            return Result(trial.id, wid, infeasible_reason=f"diverged: {exc}"), None
        metrics = dict(out.metrics)
        if out.stopped_early:
            metrics["stopped_early"] = 1.0
        log.info(
            "trial %d done: fitness=%.4g in %d steps (%.0f steps/s, %.0fs)",
            trial.id,
            metrics.get("fitness", float("nan")),
            int(metrics.get("train_steps", 0)),
            metrics.get("steps_per_second", 0.0),
            metrics.get("wall_time_s", 0.0),
        )
        return Result(trial.id, wid, metrics=metrics), out.artifact

    def _finished(self) -> bool:
        """Nothing left for this worker: no result waits on disk and no running study meant for
        it (one whose trials are all leased may still hand one back, so it keeps the worker)."""
        if self.outbox.pending():
            return False
        try:
            page = self.client.list_studies(limit=1000)
        except ServerUnavailable:
            return False
        return not any(s.state == "running" and s.executor == EXECUTOR for s in page.studies)

    def _release(self, trial: Trial) -> None:
        try:
            self.client.release(trial.id, self.opts.worker_id)
        except (ServerUnavailable, Conflict, NotFound) as exc:
            log.warning("could not give trial %d back (%s); its lease will expire", trial.id, exc)

    def _drain_outbox(self) -> None:
        if self.outbox.pending():
            try:
                self.outbox.deliver(self.client)
            except ServerUnavailable:
                log.warning(
                    "%d results stay in %s for the next worker",
                    len(self.outbox.pending()),
                    self.outbox.dir,
                )

    def _sleep(self, idle: int) -> None:
        delay = min(self.opts.poll_max_s, self.opts.poll_min_s * 2 ** min(idle - 1, 10))
        self.shutdown.wait(random.uniform(0.5, 1.0) * delay)
