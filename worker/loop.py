"""The worker process: lease -> train -> evaluate -> complete, forever (or until told to stop).

The training thread never touches the network: a companion thread heartbeats the lease, posts
the learning curve, and raises flags that the training hooks read (the server said stop, the
lease was lost, the process was asked to shut down). Each learning-curve point and the finished
result go to local disk first (the outbox) and are posted from there, so a server that is down,
restarting or killed never loses them.

What the server says is untrusted input: a trial or study this worker cannot read (it does not
fit the wire models, or its config or parameters do not parse) is completed as infeasible with
the reason, in one log line, and the worker goes on with other work.
"""

from __future__ import annotations

import contextlib
import gc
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

from autorl.client import (
    APIError,
    AutorlClientError,
    Client,
    Conflict,
    Invalid,
    NotFound,
    ServerError,
    ServerUnavailable,
    Unauthorized,
    UnexpectedResponse,
    WrongServer,
    walk_pages,
)
from autorl.client import formatting as fmt
from autorl.client.models import Lease, Study, Trial, Work
from autorl.rl.spec import TrackerConfig
from autorl.rl.studies import EXECUTOR, check_parameters, trial_seed, validate_config
from autorl.rl.tasks import Diverged, InvalidConfig

from .capabilities import Capabilities
from .outbox import (
    Outbox,
    Point,
    Result,
    adopt_orphans,
    default_outbox_root,
    outbox_dir,
)

log = logging.getLogger("autorl.worker")

# The server may be down or restarting: the worker's own loops wait and try again.
TRANSIENT = (ServerUnavailable, ServerError)
# How often the worker reads what the running studies require (while it has work, and while it
# has none): new studies are served within about this long.
CAPABILITIES_EVERY_S = 30.0
CAPABILITIES_IDLE_S = 5.0
# What a learning-curve point shows in the log, of all it holds.
_LOGGED_METRICS = ("fitness", "task_objective_mean", "standard_return_mean")


class Interrupted(Exception):
    """Raised from the training hooks to abandon a run (shutdown, or the lease was lost)."""


def workers_own() -> tuple[type[BaseException], ...]:
    """The failures of training that are the worker's own, not the trial's: its install is
    broken (a library does not import: torch, MuJoCo's bindings, gymnasium's MuJoCo envs), so
    every trial would fail the same way. (Its outbox's disk failing is the worker's too; that
    happens outside training, in Outbox.put, and ends the worker as before.) Everything else a
    trial's training raises is the trial's."""
    from gymnasium.error import DependencyNotInstalled  # loaded with training, not before

    return (ImportError, DependencyNotInstalled)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class Fatal(Exception):
    """The server refuses this worker itself (a wrong token, a malformed worker id), or the URL
    is no autorl server's: exit."""


def default_worker_id() -> str:
    return f"{socket.gethostname()}-{uuid.uuid4().hex[:6]}"


@dataclass
class WorkerOptions:
    worker_id: str
    device: str = "auto"
    max_trials: int | None = None
    exit_when_idle: bool = False
    # Where outboxes live: this worker's is <outbox_root>/<worker-id>, and it delivers what
    # stopped workers left in the others. None: default_outbox_root().
    outbox_root: Path | None = None
    torch_threads: int | None = 1
    poll_min_s: float = 1.0
    poll_max_s: float = 30.0
    progress_every_s: float = 30.0
    # Packages it says it can import (worker/capabilities.py), and whether it looks for the
    # ones the running studies require.
    packages: tuple[str, ...] = ()
    probe_packages: bool = True
    # Trackers every trial of this worker is written to, besides its study's (worker/trackers.py).
    trackers: tuple[TrackerConfig, ...] = ()


@dataclass(frozen=True)
class _Checkpoint:
    """A checkpoint to upload (held in memory: one of a dead attempt is of no use to anyone)."""

    step: int
    blob: bytes


@dataclass(frozen=True)
class _DropCheckpoint:
    """The trial's checkpoint could not be resumed from: remove it before uploading new ones."""

    step: int
    reason: str


@dataclass(frozen=True)
class _Diverged:
    """A population member's training diverged at `step`: ask for its decision."""

    step: int


@dataclass(frozen=True)
class _Unfetched:
    """An exploit whose checkpoint could not be downloaded."""

    reason: str


# What the follower sends, in order: curve points (with where each is kept on disk: None, it
# could not be written), checkpoints and a population member's divergence.
_Item = tuple[Point, Path | None] | _Checkpoint | _DropCheckpoint | _Diverged


class _Follower(threading.Thread):
    """Heartbeats one trial's lease and posts its measurements, off the training thread.

    Each measurement is written to the outbox on disk as it is made and leaves it once the server
    has it. One that cannot be posted (the server is down) is tried again with the next attempt;
    what is still unsent when training ends is posted from the outbox, before the trial's result.
    Checkpoints go in the same order as the points (a checkpoint after the points before it, so
    the curve a resumed attempt continues is whole); one not yet sent when a later one comes is
    dropped.
    """

    def __init__(
        self,
        client: Client,
        trial: Trial,
        worker_id: str,
        shutdown: threading.Event,
        outbox: Outbox,
        *,
        total_steps: int | None = None,
        progress_every_s: float = 30.0,
        population: bool = False,
    ):
        super().__init__(name=f"follow-trial-{trial.id}", daemon=True)
        # A population member: each point's answer (its decision) is handed to the training
        # thread, which waits for it (on_report).
        self.population = population
        self._answers: dict[int, Any] = {}
        self._answered = threading.Condition()
        self._last_lease: Lease | None = None
        self.client, self.trial, self.worker_id = client, trial, worker_id
        self.shutdown = shutdown
        self.outbox = outbox
        # Each point, and where it is kept on disk (None: it could not be written).
        self.measurements: queue.Queue[_Item] = queue.Queue()
        self.done = threading.Event()
        self.should_stop = threading.Event()  # the server asked the trial to stop
        self.stop_reason: str | None = None  # why (wire.Lease.stop_reason), set before the flag
        self.lost = threading.Event()  # the lease passed to another worker (or the trial went)
        self.given_back = False  # released on a shutdown, by this thread
        self.steps = 0  # written by the training thread (on_step), read here
        self.total_steps = total_steps
        self.progress_every_s = progress_every_s
        self.interval = _heartbeat_interval(trial.lease_seconds, trial.lease_expires_at)
        self._pending: list[_Item] = []
        self._checkpoint_refused = False  # said once per trial
        self._failing = False
        self._unreadable = False
        self.trackers: Any = None  # the trial's Trackers, when it has any (set before training)

    def run(self) -> None:
        last_log, last_steps = time.monotonic(), 0
        next_beat = last_log + first_beat(self.interval)
        while not self.lost.is_set():
            finishing = self.done.is_set()
            if self.shutdown.is_set() and not finishing:
                # At once, from here: the training thread may be deep in a call that checks no
                # flag (setting up the run on a busy node took 30 s in the Slurm tests), and
                # Slurm's SIGKILL follows its SIGTERM by KillWait (30 s by default).
                self._give_back()
                break
            with contextlib.suppress(queue.Empty):
                self._pending.append(self.measurements.get(timeout=0 if finishing else 0.5))
            ok = True
            if self._pending or time.monotonic() >= next_beat:
                ok = self._post_pending() if self._pending else self._heartbeat()
                # A failed post is tried again soon (well within the lease), not an interval on.
                next_beat = time.monotonic() + (self.interval if ok else min(self.interval, 2.0))
            if finishing and self.measurements.empty() and (not self._pending or not ok):
                break  # all posted, or the server is away: the outbox posts the rest
            now = time.monotonic()
            if not finishing and now - last_log >= self.progress_every_s:
                rate = (self.steps - last_steps) / (now - last_log)
                log.info("trial %d: %s", self.trial.id, self._progress(rate))
                last_log, last_steps = now, self.steps

    def _progress(self, rate: float) -> str:
        if not self.total_steps:
            return f"step {self.steps}, {rate:.0f} steps/s"
        left = max(self.total_steps - self.steps, 0) / rate if rate > 0 else float("inf")
        return (
            f"step {self.steps}/{self.total_steps} ({self.steps / self.total_steps:.0%}), "
            f"{rate:.0f} steps/s, about {fmt.duration(left)} left"
        )

    def _post_pending(self) -> bool:
        while self._pending and not self.lost.is_set():
            item = self._pending[0]
            if isinstance(item, (_Checkpoint, _DropCheckpoint)):
                if not self._send_checkpoint(item):
                    return False
                self._pending.pop(0)
                continue
            if isinstance(item, _Diverged):
                if not self._post(
                    self.client.add_measurement,
                    self.trial.id,
                    self.worker_id,
                    item.step,
                    {},
                    attempt=self.trial.attempt,
                    diverged=True,
                ):
                    return False
                self._pending.pop(0)
                self._answer(item.step)
                continue
            point, path = item
            if not self._post(
                self.client.add_measurement,
                self.trial.id,
                self.worker_id,
                point.step,
                point.metrics,
                attempt=point.attempt,
            ):
                return False
            self._pending.pop(0)
            if self.population:
                self._answer(point.step)
            if path is not None:
                path.unlink(missing_ok=True)
            log.info(
                "trial %d: step %d %s",
                self.trial.id,
                point.step,
                fmt.metrics(point.metrics, _LOGGED_METRICS),
            )
        return True

    def _send_checkpoint(self, item: _Checkpoint | _DropCheckpoint) -> bool:
        """Upload (or drop) a checkpoint; True when it is done with (sent, refused, or replaced
        by a later one waiting behind it), False to try again (the server is away)."""
        with contextlib.suppress(queue.Empty):  # what was queued meanwhile, a later one too
            while True:
                self._pending.append(self.measurements.get_nowait())
        if isinstance(item, _Checkpoint) and any(
            isinstance(later, _Checkpoint) for later in self._pending[1:]
        ):
            return True  # a later one supersedes it
        try:
            held = self.trial.attempt
            if isinstance(item, _DropCheckpoint):
                self.client.delete_checkpoint(self.trial.id, self.worker_id, attempt=held)
            else:
                self.client.upload_checkpoint(
                    self.trial.id, self.worker_id, item.step, item.blob, attempt=held
                )
                log.info("trial %d: checkpoint at step %d kept", self.trial.id, item.step)
        except (Conflict, NotFound) as exc:
            log.warning("trial %d: %s; abandoning it", self.trial.id, exc)
            self.lost.set()
            return False
        except TRANSIENT:
            return False  # the heartbeat path says the server is away; tried again soon
        except (Invalid, UnexpectedResponse) as exc:  # refused (422, 413): training goes on
            if not self._checkpoint_refused:
                log.warning(
                    "trial %d: the server refused its checkpoint at step %d (%s); training "
                    "goes on (a re-leased trial resumes from its last kept one)",
                    self.trial.id,
                    item.step,
                    exc,
                )
            self._checkpoint_refused = True
        except Exception:
            log.exception(
                "trial %d: uploading its checkpoint failed; training goes on", self.trial.id
            )
        return True

    def _give_back(self) -> None:
        log.info("trial %d: giving it back (shutdown)", self.trial.id)
        try:
            self.client.release(self.trial.id, self.worker_id)
        except UnexpectedResponse:
            pass  # given back; only the answer was unreadable
        except (Conflict, NotFound) as exc:
            log.warning("trial %d: %s", self.trial.id, exc)
            self.lost.set()
            return
        except Exception as exc:  # the server is away: the worker tries once more as it leaves
            log.warning("trial %d: could not give it back yet (%s)", self.trial.id, exc)
            return
        self.given_back = True

    def _heartbeat(self) -> bool:
        return self._post(
            self.client.heartbeat, self.trial.id, self.worker_id, attempt=self.trial.attempt
        )

    def _post(self, call: Callable[..., Lease], *args: Any, **kw: Any) -> bool:
        """One call that renews the lease; True if the server took it. Never raises: this thread
        must go on heartbeating whatever one call met."""
        self._last_lease = None
        try:
            lease = call(*args, **kw)
        except UnexpectedResponse as exc:
            if not self._unreadable:
                log.warning("trial %d: %s; training goes on", self.trial.id, exc)
            self._unreadable = True
            # A JSON object: the server took it (only the lease in it is unreadable); anything
            # else is no sign it did, so the call is tried again, as in an outage.
            return isinstance(exc.payload, dict)
        except (Conflict, NotFound) as exc:
            log.warning("trial %d: %s; abandoning it", self.trial.id, exc)
            self.lost.set()
            return False
        except TRANSIENT as exc:
            if not self._failing:  # once per outage, not every few seconds
                log.warning(
                    "trial %d: cannot reach the server (%s); training goes on", self.trial.id, exc
                )
            self._failing = True
            return False
        except Exception:
            log.exception("trial %d: posting to the server failed; training goes on", self.trial.id)
            return False
        if self._failing:
            log.info("trial %d: the server is back", self.trial.id)
            self._failing = False
        if lease.should_stop and not self.should_stop.is_set():
            self.stop_reason = lease.stop_reason
            log.info("trial %d: the server asked to stop (%s)", self.trial.id, lease.stop_reason)
            self.should_stop.set()
        self.interval = _heartbeat_interval(lease.lease_seconds, lease.lease_expires_at)
        self._last_lease = lease
        return True

    def _answer(self, step: int) -> None:
        """Hand the decision for the point at `step` (if the server made one) to the training
        thread, with the checkpoint an exploit copied into the trial."""
        lease = self._last_lease
        decision = lease.decision if lease is not None else None
        answer: Any = decision if decision is not None and decision.step == step else None
        if answer is not None and answer.action == "exploit":
            try:
                answer = (answer, self.client.download_checkpoint(self.trial.id))
            except Exception as exc:  # the training thread gives the trial back
                answer = _Unfetched(f"{type(exc).__name__}: {exc}")
        with self._answered:
            self._answers[step] = answer
            self._answered.notify_all()

    # --- the training hooks (called on the training thread: flags and local disk, no network) --

    def on_step(self, num_timesteps: int) -> bool:
        self.steps = num_timesteps
        if self.shutdown.is_set() or self.lost.is_set():
            raise Interrupted("shutdown" if self.shutdown.is_set() else "lease lost")
        return not self.should_stop.is_set()

    def on_checkpoint(self, num_timesteps: int, blob: bytes) -> None:
        """A checkpoint of the run (worker/checkpoints.py), queued for upload after the points
        before it."""
        self.measurements.put(_Checkpoint(num_timesteps, blob))

    def on_resume(self, step: int | None, error: str | None, exact: bool = True) -> None:
        """The run resumed from the trial's checkpoint (`step`), or could not (`error`): it then
        starts over, and the server's checkpoint goes before any new one is uploaded."""
        checkpoint = self.trial.checkpoint
        if error is not None:
            at = checkpoint.step if checkpoint is not None else "?"
            log.warning(
                "trial %d: its checkpoint at step %s cannot be resumed (%s); training starts over",
                self.trial.id,
                at,
                error,
            )
            self.measurements.put(_DropCheckpoint(checkpoint.step if checkpoint else 0, error))
        elif step is not None:
            how = "exactly" if exact else "with new episodes or an empty replay buffer"
            log.info(
                "trial %d resumes from its checkpoint at step %d (%s)", self.trial.id, step, how
            )

    def on_report(self, step: int, diverged: bool) -> Any:
        """A population member's question at a learning-curve point (posted already) or a
        divergence: wait for the server's decision and answer the Exploit to follow, or None.
        The training thread waits while the server is away; the lease lost or a shutdown
        abandons the run."""
        from .training import Exploit

        if diverged:
            self.measurements.put(_Diverged(step))
        with self._answered:
            while step not in self._answers:
                if self.shutdown.is_set() or self.lost.is_set():
                    raise Interrupted("shutdown" if self.shutdown.is_set() else "lease lost")
                self._answered.wait(0.5)
            answer = self._answers.pop(step)
        if isinstance(answer, _Unfetched):
            raise Interrupted(
                f"the checkpoint it was told to load cannot be fetched ({answer.reason})"
            )
        if answer is None:
            if diverged:
                log.warning(
                    "trial %d diverged at step %d and no member can replace it", self.trial.id, step
                )
            return None
        if not isinstance(answer, tuple):
            log.info(
                "trial %d: step %d: %s (%s)", self.trial.id, step, answer.action, answer.reason
            )
            return None
        decision, blob = answer
        log.info(
            "trial %d: step %d: exploit (%s): loads trial %s's checkpoint of step %s, goes on "
            "with %s (generation %d)",
            self.trial.id,
            step,
            decision.reason,
            decision.source_trial_id,
            decision.source_step,
            decision.parameters,
            decision.generation,
        )
        return Exploit(step, decision.parameters, blob)

    def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
        # The one write the training thread makes: a small file on local disk, once per
        # evaluation (which takes far longer), so that the point is kept before training goes
        # on, whatever then happens to the process. The network is the follower's.
        point = Point(self.trial.id, self.worker_id, num_timesteps, metrics, self.trial.attempt)
        try:
            path: Path | None = self.outbox.put_point(point)
        except OSError as exc:  # a full disk must not stop the run: the point stays in memory
            log.warning(
                "trial %d: cannot keep step %d on disk (%s)", self.trial.id, point.step, exc
            )
            path = None
        self.measurements.put((point, path))
        if self.trackers is not None:
            self.trackers.log(num_timesteps, metrics)  # queued: the trackers' own thread writes


def _finish_trackers(
    trackers: Any, *, metrics: dict[str, float] | None = None, reason: str | None = None
) -> None:
    if trackers is not None:
        trackers.finish(metrics, reason)


def _requirements(study: dict[str, Any]) -> list[str]:
    """A study's `requires` as the lenient page gives it (anything odd: one that no worker has,
    so that the study is not taken for one this worker can run)."""
    value = study.get("requires") or []
    if not isinstance(value, list) or not all(isinstance(r, str) for r in value):
        return ["(unreadable requirements)"]
    return value


def _object(value: object) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


def _unreadable(trial: Trial, study: Study) -> str | None:
    """Why this worker cannot run the trial as the server describes it, or None. The same
    checks train() makes first, here so that any failure (not only InvalidConfig: a value of a
    type or size nobody expected raises what it raises) is the trial's, not the worker's."""
    try:
        check_parameters(validate_config(study.config), trial.parameters)
    except InvalidConfig as exc:
        return f"invalid config: {exc}"
    except Exception as exc:  # untrusted input: whatever it breaks is reported, not raised
        return f"invalid config: cannot read it ({type(exc).__name__}: {exc})"
    return None


def first_beat(interval: float) -> float:
    """When the first heartbeat of a trial is due: at a random point of the first interval, not
    at its end. Workers started together (a cluster brought up at once: their leases a few
    milliseconds apart) would otherwise beat together for as long as their trials last, each
    beat a burst of as many requests as there are workers; a random phase spreads them over
    the interval. Never later than `interval`, which the lease's margin is sized for."""
    return interval * (1.0 - random.random())


def _heartbeat_interval(lease_seconds: float | None, expires: datetime | None) -> float:
    """A quarter of the lease (three more tries before it runs out), at most 30 s. From the
    lease's length, which needs no clock; only a server from before it (no `lease_seconds`)
    leaves the worker to compare its clock with the lease's end."""
    if lease_seconds is not None:
        return min(30.0, max(0.5, lease_seconds / 4))
    if expires is None:
        return 10.0
    remaining = (expires - datetime.now(timezone.utc)).total_seconds()
    return min(30.0, max(0.5, remaining / 4))


class Worker:
    def __init__(self, client: Client, options: WorkerOptions) -> None:
        self.client = client
        self.opts = options
        # What it advertises; raises ImportError when a declared package does not import.
        self.capabilities = Capabilities(
            declared=options.packages, probe=options.probe_packages, device=options.device
        )
        self.outbox_root = options.outbox_root or default_outbox_root()
        # Raises OutboxInUse if another process has it: two workers never share one.
        self.outbox = Outbox(outbox_dir(self.outbox_root, options.worker_id))
        self.shutdown = threading.Event()
        self.trials_done = 0
        # --exit-when-idle: the trials other workers held when this one found nothing to do,
        # with their lease's end as first seen (see _finished).
        self._held: dict[int, datetime | None] = {}
        # The result of the trial just trained, on disk: it rides on the next request for work.
        self._just_done: Path | None = None
        self._capabilities_at: float | None = None
        self._idle = False

    def install_signal_handlers(self) -> None:
        def handler(signum: int, _frame: FrameType | None) -> None:
            if self.shutdown.is_set():
                raise KeyboardInterrupt  # a second signal: leave now
            log.info("signal %d: finishing up (the current trial goes back to the queue)", signum)
            self.shutdown.set()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def run(self) -> int:
        """Returns the exit status: 0, or 2 when the server refuses this worker (Fatal)."""
        log.info(
            "worker %s polling %s (device %s, outbox %s)",
            self.opts.worker_id,
            self.client.url,
            self.opts.device,
            self.outbox.dir,
        )
        try:
            self._loop()
        except Fatal as exc:
            log.error("%s", exc)
            return 2
        finally:
            self._drain_outbox()
            self.outbox.close()
        return 0

    def _loop(self) -> None:
        idle = 0
        while not self.shutdown.is_set():
            if self.opts.max_trials is not None and self.trials_done >= self.opts.max_trials:
                log.info("%d trials done: exiting", self.trials_done)
                break
            try:
                self._deliver_everything()
                work = self._ask_for_work()
            except UnexpectedResponse as exc:
                work = None
                if self._refuse_unreadable(exc):
                    idle = 0
                    continue
            except TRANSIENT as exc:
                log.warning("server unavailable (%s); trying again", exc)
                work = None
            except (Unauthorized, Invalid) as exc:
                raise Fatal(f"the server refuses this worker: {exc}") from exc
            except WrongServer as exc:  # not an autorl server's address: waiting will not help
                raise Fatal(f"--server: {exc}") from exc
            except APIError as exc:  # e.g. a proxy in front of a restarting server
                log.warning("the server answered %s; trying again", exc)
                work = None
            self._idle = work is None
            if work is None:
                if self.opts.exit_when_idle and self._finished():
                    log.info("no work left: exiting")
                    break
                idle += 1
                self._sleep(idle)
                continue
            idle = 0
            self._held.clear()
            self.run_trial(work)

    def _deliver_everything(self) -> None:
        """This worker's outbox (but the result that goes with the next lease), then what
        workers that stopped left beside it."""
        self.outbox.deliver(self.client, skip=self._just_done)
        adopt_orphans(self.outbox_root, self.outbox.dir, self._deliver_orphan)

    def _ask_for_work(self) -> Work | None:
        """One POST /work that completes the trial just trained, if any, and leases the next:
        one round trip per trial. After a failure the result is delivered alone (complete),
        with the rest of the outbox."""
        finished, self._just_done = self._just_done, None

        self._refresh_capabilities()
        capabilities = self.capabilities.advertised()

        def lease(done: dict[str, Any] | None) -> Work | None:
            return self.client.work(
                self.opts.worker_id, [EXECUTOR], finished=done, capabilities=capabilities
            )

        if finished is None:
            return lease(None)
        return self.outbox.deliver_then_lease(self.client, finished, lease)

    def _deliver_orphan(self, box: Outbox) -> None:
        if box.pending():
            log.info(
                "delivering %d results a stopped worker left in %s", len(box.pending()), box.dir
            )
        box.deliver(self.client)

    def _refuse_unreadable(self, exc: UnexpectedResponse) -> bool:
        """The server leased a trial whose trial or study this worker cannot read: complete it
        as infeasible, with the reason, so that it neither waits for its lease to expire nor
        comes back to the next worker. False if the answer does not even name the trial."""
        payload = exc.payload if isinstance(exc.payload, dict) else {}
        trial, study = (_object(payload.get(key)) for key in ("trial", "study"))
        trial_id = trial.get("id")
        if not isinstance(trial_id, int) or isinstance(trial_id, bool):
            log.error("the server handed out work that names no trial; skipped: %s", exc)
            return False
        log.error(
            "trial %d (study %r): the worker cannot read it (%s); completing it as infeasible",
            trial_id,
            study.get("name", study.get("id", "?")),
            exc.reason,
        )
        reason = f"the worker cannot read this trial or its study: {exc.reason}"
        self.outbox.put(Result(trial_id, self.opts.worker_id, infeasible_reason=reason), None)
        try:
            self.outbox.deliver(self.client)
        except AutorlClientError as exc:  # the next poll delivers it (or finds the worker refused)
            log.warning("result of trial %d kept on disk (%s)", trial_id, exc)
        return True

    def run_trial(self, work: Work) -> None:
        trial, study = work.trial, work.study
        total = study.config.get("train_steps")
        log.info(
            "trial %d (study %r #%d, attempt %d): %s",
            trial.id,
            study.name,
            trial.number,
            trial.attempt,
            trial.parameters,
        )
        # A population member's training is its own line, never another's twin: no reuse.
        member = study.population.rule != "none"
        fingerprint, settled = (None, False) if member else self._claim(trial, study)
        if settled:
            return
        follower = _Follower(
            self.client,
            trial,
            self.opts.worker_id,
            self.shutdown,
            self.outbox,
            total_steps=total if isinstance(total, int) else None,
            progress_every_s=self.opts.progress_every_s,
            population=study.population.rule != "none",
        )
        follower.start()
        interrupted: Interrupted | None = None
        kept: Path | None = None
        try:
            result, artifact = self._train(trial, study, follower, fingerprint)
            result.attempt = trial.attempt  # the server takes it only from this attempt
            if not follower.lost.is_set():
                # On disk first, before anything else can go wrong: the server may be down.
                kept = self.outbox.put(result, artifact)
        except Interrupted as exc:
            interrupted = exc
        finally:
            follower.done.set()  # it posts the learning curve's last points, then ends
            follower.join(timeout=10)
        if follower.lost.is_set():
            log.warning("trial %d abandoned: its lease was lost", trial.id)
            self.outbox.drop_points(trial.id)
            return
        if interrupted is not None:
            self.outbox.drop_points(trial.id)  # its next attempt draws its own curve
            if follower.given_back:
                log.info("trial %d interrupted (%s); it was given back", trial.id, interrupted)
            else:
                log.info("trial %d interrupted (%s): giving it back", trial.id, interrupted)
                self._release(trial)
            return
        # Posted with the next request for work (or by _drain_outbox if there is none).
        self._just_done = kept
        self.trials_done += 1

    def _claim(self, trial: Trial, study: Study) -> tuple[str | None, bool]:
        """Name the trial's training to the server before training it (server/reuse.py):
        (fingerprint, settled). Settled: the server reused a finished identical training for it,
        or it waits for one in progress, or it is no longer this worker's: nothing to train. A
        trial whose training cannot even be named is left to _train, which reports why; a server
        that cannot be reached just means no reuse this time."""
        from .training import fingerprint  # torch is imported only when there is work

        if _unreadable(trial, study) is not None:
            return None, False
        try:
            digest = fingerprint(
                study.config,
                trial.parameters,
                seed=trial_seed(study.seed, trial.number),
                device=self.opts.device,
                torch_threads=self.opts.torch_threads,
            )
        except InvalidConfig:
            return None, False
        try:
            claim = self.client.claim(trial.id, self.opts.worker_id, digest, attempt=trial.attempt)
        except (Conflict, NotFound) as exc:
            log.warning("trial %d: %s; abandoning it", trial.id, exc)
            return digest, True
        except AutorlClientError as exc:
            log.warning("trial %d: cannot claim its training (%s); training it", trial.id, exc)
            return digest, False
        if claim.action == "reused":
            log.info(
                "trial %d: reused trial %s, an identical training (fitness %s); nothing to train",
                trial.id,
                claim.source_trial_id,
                claim.trial.value,
            )
            self.trials_done += 1
            return digest, True
        if claim.action == "deferred":
            log.info(
                "trial %d waits for trial %s, the same training going on; taking other work",
                trial.id,
                claim.source_trial_id,
            )
            return digest, True
        return digest, False

    def _train(
        self, trial: Trial, study: Study, follower: _Follower, fingerprint: str | None = None
    ) -> tuple[Result, bytes | None]:
        from .training import train  # torch is imported only when there is work

        wid = self.opts.worker_id
        unreadable = _unreadable(trial, study)
        if unreadable is not None:
            log.error("trial %d is infeasible: %s", trial.id, unreadable)
            return Result(trial.id, wid, infeasible_reason=unreadable), None
        trackers = self._trackers(trial, study)
        follower.trackers = trackers
        checkpoints = validate_config(study.config).checkpoint_every is not None
        resume_from = self._checkpoint_of(trial) if checkpoints else None
        kept = trial.checkpoint
        copied = kept if resume_from is not None and kept and kept.source_trial_id else None
        try:
            out = train(
                study.config,
                trial.parameters,
                seed=trial_seed(study.seed, trial.number),
                hooks=follower,
                device=self.opts.device,
                torch_threads=self.opts.torch_threads,
                log_outputs=trackers.sb3_outputs if trackers is not None else (),
                resume_from=resume_from,
                on_checkpoint=follower.on_checkpoint if checkpoints else None,
                on_resume=follower.on_resume,
                checkpoint_meta={
                    "study_id": study.id,
                    "trial_id": trial.id,
                    "attempt": trial.attempt,
                },
                # An exploit's copy (its worker died before following it): go on as it would.
                resume_at=copied.step if copied is not None else None,
                on_report=follower.on_report if follower.population else None,
            )
        except InvalidConfig as exc:
            log.error("trial %d is infeasible: invalid config: %s", trial.id, exc)
            _finish_trackers(trackers, reason=f"invalid config: {exc}")
            return Result(trial.id, wid, infeasible_reason=f"invalid config: {exc}"), None
        except Diverged as exc:
            log.warning("trial %d diverged: %s", trial.id, exc)
            _finish_trackers(trackers, reason=f"diverged: {exc}")
            return Result(trial.id, wid, infeasible_reason=f"diverged: {exc}"), None
        except Interrupted as exc:
            _finish_trackers(trackers, reason=f"interrupted: {exc}")
            raise
        except workers_own():
            # A broken install (torch or MuJoCo cannot load): every trial would fail here, so
            # the lease is left to expire (the trial runs elsewhere) and this worker stops.
            log.exception("trial %d: this worker cannot train (its install); it stops", trial.id)
            raise
        except Exception as exc:
            # Anything else is the trial's: out of memory (MemoryError, numpy's
            # _ArrayMemoryError, torch.OutOfMemoryError), a native library's error raised as an
            # exception, a size nobody refused. One study must not stop every worker that leases
            # it: the trial completes as infeasible with the reason, the worker goes on.
            reason = f"training failed: {_first_line(exc)}"
            log.exception("trial %d is infeasible: %s", trial.id, reason)
            del exc
            gc.collect()  # what the failed run allocated, before the next trial
            return Result(trial.id, wid, infeasible_reason=reason), None
        metrics = dict(out.metrics)
        # A trial the study's early-stopping rule stopped is a normal completed trial evaluated
        # at `train_steps` < the budget; one stopped with its study says so apart.
        early = out.stopped_early and follower.stop_reason == "early_stopped"
        metrics["stopped_early"] = 1.0 if early else 0.0
        if out.stopped_early and not early:
            metrics["study_stopped"] = 1.0
        # Only a full training in one go is a result of its fingerprint, for later identical
        # ones to reuse: not one stopped early, nor one resumed from a checkpoint (an exact
        # resume gives the same result, but nothing here proves it was exact on this machine).
        full = fingerprint if not out.stopped_early and out.resumed is None else None
        _finish_trackers(trackers, metrics=metrics)
        log.info(
            "trial %d done: fitness=%.4g in %d steps (%.0f steps/s, %.0fs)%s",
            trial.id,
            metrics.get("fitness", float("nan")),
            int(metrics.get("train_steps", 0)),
            metrics.get("steps_per_second", 0.0),
            metrics.get("wall_time_s", 0.0),
            " (stopped early)" if out.stopped_early else "",
        )
        return Result(trial.id, wid, metrics=metrics, fingerprint=full), out.artifact

    def _checkpoint_of(self, trial: Trial) -> bytes | None:
        """The checkpoint a trial leased again resumes from, if it has one; None (it starts
        over, said in one line) when it cannot be fetched."""
        if trial.checkpoint is None:
            return None
        try:
            return self.client.download_checkpoint(trial.id)
        except AutorlClientError as exc:
            log.warning(
                "trial %d: its checkpoint at step %d cannot be fetched (%s); training starts over",
                trial.id,
                trial.checkpoint.step,
                exc,
            )
            return None

    def _trackers(self, trial: Trial, study: Study) -> Any:
        """The trial's Trackers (its study's and this worker's), or None when it has none. The
        config was read by _unreadable already; what it says of trackers cannot fail a trial."""
        cfg = validate_config(study.config)
        configs = [*cfg.trackers, *self.opts.trackers]
        if not configs:
            return None
        from autorl.rl.algorithms import effective_hyperparameters
        from autorl.rl.spec import parameter_hyperparameters, reward_weights

        from .trackers import RunInfo, Trackers

        params = check_parameters(cfg, trial.parameters)
        overrides = {**cfg.hyperparameters, **parameter_hyperparameters(cfg, params)}
        try:
            hp = effective_hyperparameters(cfg.algorithm, cfg.preset, overrides, cfg.train_steps)
        except InvalidConfig:
            hp = overrides  # train() says why; the run still shows what was asked for
        run = RunInfo(
            study=study.name,
            study_id=study.id,
            trial_id=trial.id,
            trial_number=trial.number,
            attempt=trial.attempt,
            worker_id=self.opts.worker_id,
            algorithm=cfg.algorithm,
            task=cfg.task,
            search=cfg.search,
            weights=reward_weights(cfg, params) if cfg.search == "reward" else {},
            hyperparameters=hp,
        )
        try:
            return Trackers(configs, run)
        except Exception:  # a tracker never fails a trial
            log.exception(
                "trial %d: trackers could not be set up; it trains without them", trial.id
            )
            return None

    def _finished(self) -> bool:
        """Whether nothing can come to this worker any more (--exit-when-idle), asked when the
        server had no trial for it: no result waits on disk; no running study meant for it that
        it can run (its requirements met) holds a queued trial or room for another (those are
        handed out as soon as a running trial ends); and every trial that other workers hold has
        had its lease renewed since this worker began to wait, so its holder is alive and will
        finish it. A trial whose holder died is not renewed: it comes back when its lease
        expires and this worker takes it. Anything it cannot read keeps it (a wrong guess here
        would leave work undone)."""
        if self.outbox.pending():
            return False
        held: dict[int, datetime | None] = {}
        try:
            for study in walk_pages(self._study_page):
                if study.get("state") != "running" or study.get("executor") != EXECUTOR:
                    continue
                if not self.capabilities.can_run(_requirements(study)):
                    continue  # not for this worker: another one takes its trials
                counts, total = study.get("counts"), study.get("max_trials")
                if not isinstance(counts, dict) or not isinstance(total, int):
                    return False
                if counts.get("queued") or sum(counts.values()) < total:
                    return False
                if counts.get("active"):
                    for trial in self.client.iter_trials(int(study["id"]), state="active"):
                        held[trial.id] = trial.lease_expires_at
        except (AutorlClientError, TypeError, ValueError):
            return False
        renewed = all(
            first is not None and now is not None and now > first
            for first, now in ((self._held.get(t), expires) for t, expires in held.items())
        )
        self._held = {t: self._held.get(t, expires) for t, expires in held.items()}
        return renewed

    def _refresh_capabilities(self) -> None:
        """Look at what the running studies require (every CAPABILITIES_EVERY_S, more often
        while there is no work): the capabilities it advertises are those it meets."""
        now = time.monotonic()
        every = CAPABILITIES_IDLE_S if self._idle else CAPABILITIES_EVERY_S
        if self._capabilities_at is not None and now - self._capabilities_at < every:
            return
        self._capabilities_at = now
        try:
            studies = list(walk_pages(self._study_page))
        except AutorlClientError as exc:  # the next ask tries again; the lease says the rest
            log.debug("cannot read the studies' requirements (%s)", exc)
            return
        self.capabilities.consider(r for s in studies for r in _requirements(s))

    def _study_page(self, offset: int) -> tuple[list[dict[str, Any]], int]:
        """A page of studies as plain dicts, read leniently: one odd study (it does not fit the
        wire models) must not make the worker think there is nothing to do, nor kill it."""
        try:
            # The server filters; the check in _finished stays for a server from before the
            # filters, which ignores them.
            page = self.client.list_studies(
                offset=offset, limit=1000, state="running", executor=EXECUTOR
            )
            return [s.model_dump() for s in page.studies], page.total
        except UnexpectedResponse as exc:
            payload = exc.payload if isinstance(exc.payload, dict) else {}
            studies = payload.get("studies")
            total = payload.get("total")
            if not isinstance(studies, list) or not isinstance(total, int):
                raise
            return [s for s in studies if isinstance(s, dict)], total

    def _release(self, trial: Trial) -> None:
        try:
            self.client.release(trial.id, self.opts.worker_id, attempt=trial.attempt)
        except UnexpectedResponse:
            pass  # given back; only the answer was unreadable
        except (ServerUnavailable, APIError) as exc:
            log.warning("could not give trial %d back (%s); its lease will expire", trial.id, exc)

    def _drain_outbox(self) -> None:
        if self.outbox.pending():
            with contextlib.suppress(AutorlClientError):
                self.outbox.deliver(self.client)
            if self.outbox.pending():
                log.warning(
                    "%d results stay in %s for the next worker",
                    len(self.outbox.pending()),
                    self.outbox.dir,
                )

    def _sleep(self, idle: int) -> None:
        delay = min(self.opts.poll_max_s, self.opts.poll_min_s * 2 ** min(idle - 1, 10))
        self.shutdown.wait(random.uniform(0.5, 1.0) * delay)
