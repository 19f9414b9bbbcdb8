"""Finished results kept on local disk until the server has them, so a result is never lost
to a server that is down or restarting.

One result is `trial-<id>-<worker>.json` (written last, atomically: its presence means the result
is whole) and, where there is a policy, `trial-<id>-<worker>.artifact`. A result the server
rejects as malformed is renamed `*.rejected` (kept for a human, never posted again).
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from autorl.client import Client, Conflict, Invalid, NotFound

log = logging.getLogger(__name__)


@dataclass
class Result:
    trial_id: int
    worker_id: str
    metrics: dict[str, float] | None = None
    infeasible_reason: str | None = None


class Outbox:
    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)

    def put(self, result: Result, artifact: bytes | None) -> None:
        stem = _stem(result)
        if artifact is not None:
            _atomic_write(self.dir / f"{stem}.artifact", artifact)
        _atomic_write(self.dir / f"{stem}.json", json.dumps(asdict(result)).encode())

    def pending(self) -> list[Path]:
        return sorted(self.dir.glob("trial-*.json"))

    def deliver(self, client: Client) -> int:
        """Post every pending result. ServerUnavailable and ServerError propagate (the server is
        away: try again later; the result stays), as does Unauthorized. Returns how many were
        delivered, or dropped because the server no longer wants them (another worker has the
        trial, or it was deleted)."""
        done = 0
        for path in self.pending():
            try:
                result = Result(**json.loads(path.read_text()))
            except FileNotFoundError:  # another worker on this machine delivered it
                continue
            except (ValueError, TypeError) as exc:  # not ours, or damaged: keep it aside
                log.error("%s is not a result (%s); renamed .rejected", path, exc)
                path.rename(path.with_suffix(".rejected"))
                continue
            artifact = path.with_suffix(".artifact")
            try:
                self._post(client, result, artifact)
            except (Conflict, NotFound) as exc:
                log.warning("the server refused the result of trial %d: %s", result.trial_id, exc)
            except Invalid as exc:
                log.error(
                    "the server rejects the result of trial %d (%s); kept as %s",
                    result.trial_id,
                    exc,
                    path.with_suffix(".rejected"),
                )
                path.rename(path.with_suffix(".rejected"))
                done += 1
                continue
            for p in (artifact, path):
                p.unlink(missing_ok=True)
            done += 1
        return done

    @staticmethod
    def _post(client: Client, result: Result, artifact: Path) -> None:
        uploaded = not artifact.exists()
        if not uploaded:
            # The policy first, so that a finished trial has its policy at once; but the server
            # takes it only from the lease holder, and a lease that expired while the server was
            # away may already be back in the queue, where the completion is still welcome: then
            # the policy goes up after the completion.
            try:
                client.upload_artifact(result.trial_id, result.worker_id, artifact.read_bytes())
                uploaded = True
            except Conflict:
                pass
        client.complete(
            result.trial_id,
            result.worker_id,
            result.metrics,
            infeasible_reason=result.infeasible_reason,
        )
        if not uploaded:
            client.upload_artifact(result.trial_id, result.worker_id, artifact.read_bytes())
        log.info("delivered the result of trial %d", result.trial_id)


def _stem(result: Result) -> str:
    # Worker ids may hold '/' or ':' (the API allows them); file names may not.
    return f"trial-{result.trial_id}-" + re.sub(r"[^\w.@+-]", "_", result.worker_id)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def default_outbox_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "autorl" / "outbox"
