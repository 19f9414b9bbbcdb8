"""What a worker produced, kept on local disk until the server has it, so that nothing is lost
to a server that is down or restarting.

One result is `trial-<id>-<worker>.json` (written last, atomically: its presence means the result
is whole) and, where there is a policy, `trial-<id>-<worker>.artifact`. A learning-curve point is
`curve-<id>-<worker>-<step>.json`; the points of a trial are posted before its result (the
server takes them only while the trial is open). A file the server rejects as malformed is
renamed `*.rejected` (kept for a human, never posted again).

An outbox belongs to one process at a time: it holds an exclusive lock on `.lock` in the folder
while it is open, so two workers never deliver (or discard) each other's files. Each worker has
its own folder, `<root>/<worker-id>` (the root is `$XDG_STATE_HOME/autorl/outbox` by default),
the id written so that distinct ids never share a folder (`encode`); what a worker that died
left in its folder is delivered by the next worker that uses the same root (`adopt_orphans`).

An outbox only ever touches files it wrote. Its folder carries a marker, `.autorl-outbox`,
written when the folder is made: a root may be a folder that holds other things too, and only
marked folders are outboxes (a worker refuses to make its own in a folder that has other files,
and adopts no folder without the marker). A folder of the layout before the marker (`.lock`
written by an outbox, and nothing but outbox files) is an outbox too: it is marked and delivered.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

from autorl.client import (
    Client,
    Conflict,
    Invalid,
    NotFound,
    ServerUnavailable,
    UnexpectedResponse,
)

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass
class Result:
    trial_id: int
    worker_id: str
    metrics: dict[str, float] | None = None
    infeasible_reason: str | None = None
    attempt: int | None = None  # the lease it was made in (None: a file from before attempts)
    fingerprint: str | None = None  # the training it fully results from (server/reuse.py)


@dataclass
class Point:
    """One learning-curve point (a measurement) of a trial."""

    trial_id: int
    worker_id: str
    step: int
    metrics: dict[str, float]
    attempt: int | None = None


class OutboxInUse(RuntimeError):
    """Another process has this outbox open (or its folder holds files no outbox wrote)."""


MARKER = ".autorl-outbox"  # an outbox's folder: the files beside it are an outbox's
_LOCK = ".lock"
# Every name an outbox writes (and, before the marker, wrote): results and their policies, curve
# points, what the server rejected, atomic writes under way, the lock.
_OURS = re.compile(r"(trial|curve)-\d+-[^/]+\.(json|artifact|rejected)(\.tmp\d+)?|\.lock")


class Outbox:
    """A folder of results and curve points, locked by this process while it is open.

    Raises OutboxInUse if another process holds it."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        directory.mkdir(parents=True, exist_ok=True)
        if _kind(directory) == "foreign":
            raise OutboxInUse(
                f"{directory} holds files that no autorl outbox wrote: give the worker a folder "
                "of its own (--outbox, or another --worker-id)"
            )
        self._lock = _lock(directory)
        (directory / MARKER).touch()  # made here, or one of the layout before the marker
        self._drop_stale_points()

    def close(self) -> None:
        self._lock.close()  # closing the file releases the lock

    # --- writing --------------------------------------------------------------------------

    def put(self, result: Result, artifact: bytes | None) -> Path:
        """Keep a result (and its policy); returns the result's file."""
        stem = _stem(result.trial_id, result.worker_id)
        if artifact is not None:
            _atomic_write(self.dir / f"{stem}.artifact", artifact)
        path = self.dir / f"{stem}.json"
        _atomic_write(path, json.dumps(asdict(result)).encode())
        return path

    def put_point(self, point: Point) -> Path:
        name = f"curve-{point.trial_id}-{encode(point.worker_id)}-{point.step:015d}.json"
        path = self.dir / name
        _atomic_write(path, json.dumps(asdict(point)).encode())
        return path

    def drop_points(self, trial_id: int) -> None:
        """Forget a trial's unsent curve points (the trial was given back or lost: its next
        attempt draws its own curve)."""
        for path in self._points(trial_id):
            path.unlink(missing_ok=True)

    # --- reading --------------------------------------------------------------------------

    def pending(self) -> list[Path]:
        return sorted(self.dir.glob("trial-*.json"))

    def pending_points(self) -> list[Path]:
        return sorted(self.dir.glob("curve-*.json"))

    def _points(self, trial_id: int) -> list[Path]:
        return sorted(self.dir.glob(f"curve-{trial_id}-*.json"))

    def _drop_stale_points(self) -> None:
        # On opening, nothing of this process is training yet: points without a result are of a
        # trial whose run ended without one (the worker was killed), which runs again anyway.
        with_result = {_trial_of(p) for p in self.pending()}
        for path in self.pending_points():
            if _trial_of(path) not in with_result:
                path.unlink(missing_ok=True)

    # --- delivering -----------------------------------------------------------------------

    def deliver(self, client: Client, *, skip: Path | None = None) -> int:
        """Post every pending result (but `skip`), each after its trial's curve points.
        ServerUnavailable and ServerError propagate (the server is away: try again later; the
        files stay), as does Unauthorized. Returns how many results were delivered, or dropped
        because the server no longer wants them (another worker has the trial, or it was
        deleted)."""
        done = 0
        for path in self.pending():
            if path == skip:
                continue
            result = self._read(path)
            if result is None:
                continue
            self._deliver_points(client, result.trial_id)
            artifact = path.with_suffix(".artifact")
            try:
                self._post(client, result, artifact)
            except (Conflict, NotFound, Invalid) as exc:
                self._refused(path, result, exc)
            else:
                self._acknowledged(path)
            done += 1
        return done

    def deliver_then_lease(
        self, client: Client, path: Path, lease: Callable[[dict[str, Any] | None], T]
    ) -> T:
        """Hand over the result at `path` in the request that asks for the next trial:
        `lease(finished)` is one POST /work that completes the trial and leases another. Its
        curve points and its policy go first (the server takes them only while the trial is
        open). A result the server refuses is dealt with as `deliver` does, and the next trial
        is asked for without it; what `lease` raises otherwise propagates with the file kept
        (a result is removed only once the server acknowledged it)."""
        result = self._read(path)
        if result is None:
            return lease(None)
        self._deliver_points(client, result.trial_id)
        artifact = path.with_suffix(".artifact")
        try:
            if artifact.exists() and not self._upload_first(client, result, artifact):
                # Refused: the completion alone says why (deliver's path), then a lease alone.
                self._post(client, result, artifact)
                self._acknowledged(path)
                return lease(None)
            finished: dict[str, Any] = {"trial_id": result.trial_id}
            if result.attempt is not None:
                finished["attempt"] = result.attempt
            if result.infeasible_reason is not None:
                finished["infeasible_reason"] = result.infeasible_reason
            else:
                finished["metrics"] = result.metrics
                if result.fingerprint is not None:
                    finished["fingerprint"] = result.fingerprint
            try:
                work = lease(finished)
            except UnexpectedResponse as exc:
                if not isinstance(exc.payload, dict):  # no sign the server saw it: kept
                    raise ServerUnavailable(f"{exc}; taken as the server being away") from exc
                self._acknowledged(path)  # completed; only the leased trial is unreadable
                raise
        except (Conflict, NotFound, Invalid) as exc:
            # The lease itself cannot be what was refused: this worker's id and executors were
            # taken by the lease that gave it the trial, so the refusal is the completion's.
            self._refused(path, result, exc)
            return lease(None)
        self._acknowledged(path)
        log.info("delivered the result of trial %d", result.trial_id)
        return work

    def _read(self, path: Path) -> Result | None:
        """The result kept at `path`; None if it is gone or is not one (renamed .rejected)."""
        try:
            return Result(**json.loads(path.read_text()))
        except FileNotFoundError:  # delivered meanwhile (by the follower thread's retry)
            return None
        except (ValueError, TypeError) as exc:  # not ours, or damaged: keep it aside
            log.error("%s is not a result (%s); renamed .rejected", path, exc)
            path.rename(path.with_suffix(".rejected"))
            return None

    @staticmethod
    def _refused(path: Path, result: Result, exc: Exception) -> None:
        """The server will not take this result: a conflict or a deleted trial drops it (another
        worker has the trial, or nobody wants it); a malformed one is kept for a human."""
        if not isinstance(exc, Invalid):
            log.warning("the server refused the result of trial %d: %s", result.trial_id, exc)
            Outbox._acknowledged(path)
            return
        log.error(
            "the server rejects the result of trial %d (%s); kept as %s",
            result.trial_id,
            exc,
            path.with_suffix(".rejected"),
        )
        path.rename(path.with_suffix(".rejected"))

    @staticmethod
    def _acknowledged(path: Path) -> None:
        for p in (path.with_suffix(".artifact"), path):
            p.unlink(missing_ok=True)

    def _deliver_points(self, client: Client, trial_id: int) -> None:
        for path in self._points(trial_id):
            try:
                point = Point(**json.loads(path.read_text()))
            except FileNotFoundError:
                continue
            except (ValueError, TypeError) as exc:
                log.error("%s is not a curve point (%s); renamed .rejected", path, exc)
                path.rename(path.with_suffix(".rejected"))
                continue
            try:
                _send(
                    client.add_measurement,
                    point.trial_id,
                    point.worker_id,
                    point.step,
                    point.metrics,
                    attempt=point.attempt,
                )
            except (Conflict, NotFound) as exc:
                log.warning("the server refused step %d of trial %d: %s", point.step, trial_id, exc)
            except Invalid as exc:
                log.error("the server rejects step %d of trial %d: %s", point.step, trial_id, exc)
                path.rename(path.with_suffix(".rejected"))
                continue
            path.unlink(missing_ok=True)

    @staticmethod
    def _upload_first(client: Client, result: Result, artifact: Path) -> bool:
        """The policy, before the completion: the server takes it only from the trial's holder
        and never once the trial is finished. False if it refused it (the lease passed to
        another attempt, or the trial is finished: the completion then says which)."""
        try:
            _send(
                client.upload_artifact,
                result.trial_id,
                result.worker_id,
                artifact.read_bytes(),
                attempt=result.attempt,
            )
        except Conflict:
            return False
        return True

    @staticmethod
    def _post(client: Client, result: Result, artifact: Path) -> None:
        if artifact.exists():
            Outbox._upload_first(client, result, artifact)
        _send(
            client.complete,
            result.trial_id,
            result.worker_id,
            result.metrics,
            infeasible_reason=result.infeasible_reason,
            attempt=result.attempt,
            fingerprint=result.fingerprint,
        )
        log.info("delivered the result of trial %d", result.trial_id)


def _send(call: Callable[..., object], *args: Any, **kw: Any) -> None:
    """One call that hands something over. A success whose answer does not fit the wire models
    still took it if the answer is a JSON object (a server newer than this worker, or odd data
    in the trial); anything else (say, a proxy's HTML page) is no sign the server saw the call,
    so the file stays, as if the server were away."""
    try:
        call(*args, **kw)
    except UnexpectedResponse as exc:
        if not isinstance(exc.payload, dict):
            raise ServerUnavailable(f"{exc}; taken as the server being away") from exc
        log.warning("%s (the server took it)", exc)


def adopt_orphans(root: Path, own: Path, deliver: Callable[[Outbox], object]) -> None:
    """Call `deliver` on each outbox under `root` (other than `own`) that no running process
    holds: what a worker that died left behind. Each is locked by this process meanwhile, and
    removed if it is empty afterwards. What `deliver` raises propagates (the rest wait)."""
    try:
        folders = sorted(p for p in root.iterdir() if p.is_dir() and p.resolve() != own.resolve())
    except FileNotFoundError:
        return
    for folder in folders:
        try:
            if _kind(folder) not in ("outbox", "before-marker"):
                continue  # not an outbox: someone else's folder, left as it is
            box = Outbox(folder)
        except (OutboxInUse, OSError):
            continue  # its worker is alive (or the folder just went)
        try:
            deliver(box)
        finally:
            if not box.pending() and not box.pending_points():
                # Unlink the lock before closing it: a process that opens the folder now makes
                # a new lock file, and the removal below then leaves the folder to it.
                (folder / MARKER).unlink(missing_ok=True)
                (folder / _LOCK).unlink(missing_ok=True)
                with contextlib.suppress(OSError):  # not empty: someone else's now, or kept
                    folder.rmdir()
            box.close()


def _lock(directory: Path) -> IO[Any]:
    for attempt in range(3):
        directory.mkdir(parents=True, exist_ok=True)
        try:
            f = open(directory / _LOCK, "a+")  # noqa: SIM115 - held open for the outbox's life
            break
        except FileNotFoundError:  # an adopting worker removed the empty folder just now
            if attempt == 2:
                raise
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise OutboxInUse(
            f"outbox {directory} is in use by {holder}; give each worker its own "
            "(a distinct --worker-id or --outbox)"
        ) from None
    f.truncate(0)
    f.write(f"pid {os.getpid()}\n")
    f.flush()
    return f


def _kind(folder: Path) -> str:
    """ "outbox" (marked), "before-marker" (the layout before the marker: a lock an outbox wrote
    and nothing but outbox files), "empty", or "foreign" (anything else: not an outbox's)."""
    names = {p.name for p in folder.iterdir()}
    if MARKER in names:
        return "outbox"
    if not names:
        return "empty"
    if _LOCK in names and all(_OURS.fullmatch(n) for n in names) and _lock_is_ours(folder):
        return "before-marker"
    return "foreign"


def _lock_is_ours(folder: Path) -> bool:
    try:
        text = (folder / _LOCK).read_text(errors="replace")
    except OSError:
        return False
    return re.fullmatch(r"(pid \d+\n)?", text) is not None


# Characters a worker id keeps as they are in file names; any other (the API allows '/', ':',
# '_' and any Unicode letter) is written %XX per UTF-8 byte, '%' and '_' included, so that
# distinct ids never share a name ('a/b', 'a:b' and 'a_b' all were 'a_b' before).
_PLAIN = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789.@+-")
_MAX_NAME = 120  # past it (a long id, many escapes): a prefix and a digest (names <= 255 bytes)


def encode(worker_id: str) -> str:
    """A worker id as a file-name part: injective, never '.', '..' or hidden (a leading '.' is
    escaped), and short enough for any file system."""
    out = "".join(c if c in _PLAIN else "".join(f"%{b:02X}" for b in c.encode()) for c in worker_id)
    if out.startswith("."):
        out = "%2E" + out[1:]
    if len(out) > _MAX_NAME:
        # '~' is always escaped above, so a digested name never equals a plain one.
        digest = hashlib.sha256(worker_id.encode()).hexdigest()[:40]
        out = f"{out[:64]}~{digest}"
    return out


def _stem(trial_id: int, worker_id: str) -> str:
    return f"trial-{trial_id}-{encode(worker_id)}"


def _trial_of(path: Path) -> str:
    return path.name.split("-", 2)[1]


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def default_outbox_root() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "autorl" / "outbox"


def outbox_dir(root: Path, worker_id: str) -> Path:
    """The outbox folder of a worker under `root` (distinct ids, distinct folders)."""
    return root / encode(worker_id)
