"""Finished results kept on local disk until the server has them, so a result is never lost
to a server that is down or restarting."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from autorl.client import Client, Conflict, NotFound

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
        stem = f"trial-{result.trial_id}-{result.worker_id}"
        if artifact is not None:
            _atomic_write(self.dir / f"{stem}.artifact", artifact)
        _atomic_write(self.dir / f"{stem}.json", json.dumps(asdict(result)).encode())

    def pending(self) -> list[Path]:
        return sorted(self.dir.glob("trial-*.json"))

    def deliver(self, client: Client) -> int:
        """Post every pending result; ServerUnavailable propagates (try again later). Returns
        how many were delivered (or dropped because the server no longer wants them)."""
        done = 0
        for path in self.pending():
            try:
                result = Result(**json.loads(path.read_text()))
            except FileNotFoundError:  # another worker on this machine delivered it
                continue
            artifact = path.with_suffix(".artifact")
            try:
                if artifact.exists():
                    client.upload_artifact(result.trial_id, result.worker_id, artifact.read_bytes())
                client.complete(
                    result.trial_id,
                    result.worker_id,
                    result.metrics,
                    infeasible_reason=result.infeasible_reason,
                )
                log.info("delivered the result of trial %d", result.trial_id)
            except (Conflict, NotFound) as exc:
                log.warning("the server refused the result of trial %d: %s", result.trial_id, exc)
            for p in (artifact, path):
                p.unlink(missing_ok=True)
            done += 1
        return done


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def default_outbox_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "autorl" / "outbox"
