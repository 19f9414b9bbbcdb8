"""The processes of a local run: the embedded `autorl server` on the run's SQLite file and the
`autorl-worker` processes. Each runs in its own session (process group), so a Ctrl-C at the
terminal reaches only the runner, which then stops them in order: workers first (they give
their trials back while the server is still there), the server last."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import IO, Any

import httpx

from autorl.server.process import (
    free_port,
    server_command,
    server_env,
    spawn,
    stop_process,
    wait_http,
)

from .launchers import Launcher, WorkerSpec

log = logging.getLogger("autorl.experiments")

SERVER_FILE = "server.json"  # the URL of the run's server while it runs


class ProcessError(RuntimeError):
    """A process of the run failed to start or died."""


def log_tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except FileNotFoundError:
        return ""


def _terminate(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)


def _popen(cmd: list[str], out: IO[bytes], env: dict[str, str]) -> subprocess.Popen[bytes]:
    # A session of its own (a Ctrl-C at the terminal reaches the runner only), and gone with
    # the runner even if it is killed outright.
    return spawn(cmd, out=out, env=env, die_with_parent=True)


class LocalServer:
    """`autorl server` on `<run>/autorl.db`, on a free loopback port."""

    def __init__(
        self,
        run_dir: Path,
        *,
        lease_seconds: float = 120.0,
        host: str = "127.0.0.1",
        token: str | None = None,
    ) -> None:
        self.run_dir = run_dir
        self.db_path = run_dir / "autorl.db"
        self.log_path = run_dir / "logs" / "server.log"
        self.lease_seconds = lease_seconds
        # Another address than loopback: workers on other machines (a Slurm job) reach it, and
        # then every call must carry `token`.
        self.host = host
        self.token = token
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""
        self._log: IO[bytes] | None = None

    def start(self, timeout: float = 60.0) -> str:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        port = free_port()
        # Short leases: a trial held by a worker that was killed outright comes back soon.
        cmd = server_command(
            f"sqlite:///{self.db_path.resolve()}",
            port=port,
            lease_seconds=self.lease_seconds,
            host=self.host,
        )
        self._log = self.log_path.open("ab")
        # The token (with --listen elsewhere than loopback) in its environment, not on its
        # command line (which ps shows).
        self.proc = _popen(cmd, self._log, server_env(self.token))
        self.url = f"http://{_url_host(self.host)}:{port}"
        self._wait_healthy(timeout)
        (self.run_dir / SERVER_FILE).write_text(json.dumps({"url": self.url, "pid": self.proc.pid}))
        return self.url

    def _wait_healthy(self, timeout: float) -> None:  # /healthz needs no token
        assert self.proc is not None
        try:
            wait_http(self.url + "/healthz", timeout=timeout, proc=self.proc)
        except RuntimeError:
            raise ProcessError(
                f"the server exited with code {self.proc.returncode}:\n{log_tail(self.log_path)}"
            ) from None
        except TimeoutError:
            self.stop()
            raise ProcessError(
                f"the server did not answer within {timeout:.0f}s (see {self.log_path})"
            ) from None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 20.0) -> None:
        (self.run_dir / SERVER_FILE).unlink(missing_ok=True)
        if self.proc is not None:
            stop_process(self.proc, timeout=timeout)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> LocalServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def running_server_url(run_dir: Path) -> str | None:
    """The URL of the run's server if one is up now (a run in progress), else None."""
    try:
        url = json.loads((run_dir / SERVER_FILE).read_text())["url"]
        # Seconds, not one: a server on a busy machine answered /healthz in 1.05 s, and a run
        # folder whose run goes on must not be started a second time.
        if httpx.get(url + "/healthz", timeout=5.0).status_code == 200:
            return str(url)
    except (OSError, ValueError, KeyError, httpx.HTTPError):
        pass
    return None


class WorkerPool(Launcher):
    """N `autorl-worker` processes on this machine against one server, replaced if one dies
    (up to 3 restarts per worker), stopped together: the `local` launcher.

    Workers share the run's outbox folder: a result that could not be delivered before a worker
    stopped is delivered by the next one (and never to another run's server).
    """

    name = "local"

    def __init__(self, spec: WorkerSpec, options: Any = None) -> None:
        self.server_url = spec.server_url
        self.count = spec.count
        self.run_dir = spec.run_dir
        self.token = spec.token
        self.max_restarts = 3 * spec.count
        self.poll_max_s = spec.poll_max_s
        # A chunk of a long run (spec.max_trials): a worker that exits with status 0 after its
        # share is done, not dead, and is not replaced.
        self.max_trials = spec.max_trials
        self.finished: set[str] = set()
        self.restarts = 0
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: dict[str, IO[bytes]] = {}
        self._tag = uuid.uuid4().hex[:4]

    def start(self) -> None:
        for i in range(self.count):
            self._spawn(f"local-{self._tag}-{i}")

    def _spawn(self, worker_id: str) -> None:
        logs = self.run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        index = worker_id.rsplit("-", 1)[-1]
        out = self._logs.get(worker_id) or (logs / f"worker-{index}.log").open("ab")
        self._logs[worker_id] = out
        cmd = [
            sys.executable,
            "-m",
            "autorl.worker.cli",
            "--server",
            self.server_url,
            "--worker-id",
            worker_id,
            "--outbox",
            str((self.run_dir / "outbox").resolve()),
            "--poll-max",
            str(self.poll_max_s),
        ]
        if self.max_trials is not None:
            cmd += ["--max-trials", str(self.max_trials)]
        env = dict(os.environ)
        env.pop("AUTORL_TOKEN", None)
        if self.token:
            env["AUTORL_TOKEN"] = self.token
        self.procs[worker_id] = _popen(cmd, out, env)

    def check(self) -> None:
        """Replace workers that died; ProcessError when they keep dying."""
        for worker_id, proc in list(self.procs.items()):
            if proc.poll() is None or worker_id in self.finished:
                continue
            if self.max_trials is not None and proc.returncode == 0:
                self.finished.add(worker_id)  # its share of the chunk is done
                continue
            if self.restarts >= self.max_restarts:
                raise ProcessError(
                    f"workers keep dying ({self.restarts} restarts); last one exited with "
                    f"{proc.returncode}:\n{log_tail(Path(self._logs[worker_id].name))}"
                )
            self.restarts += 1
            log.warning("worker %s exited with %s: starting it again", worker_id, proc.returncode)
            self._spawn(worker_id)

    def alive(self) -> list[str]:
        return [w for w, p in self.procs.items() if p.poll() is None]

    @property
    def done(self) -> bool:
        """Every worker has trained its `max_trials` and exited (never, without a budget)."""
        return self.max_trials is not None and self.finished == set(self.procs)

    def describe(self) -> str:
        return f"{self.count} local workers"

    def stop(self, timeout: float = 60.0) -> None:
        """SIGTERM: each worker gives its trial back to the queue and exits. A second Ctrl-C
        while waiting (or the timeout) kills them; their trials then come back when their
        leases expire."""
        for proc in self.procs.values():
            if proc.poll() is None:
                _terminate(proc)
        deadline = time.monotonic() + timeout
        try:
            for proc in self.procs.values():
                try:
                    proc.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    _terminate(proc, signal.SIGKILL)
                    proc.wait()
        except KeyboardInterrupt:
            for proc in self.procs.values():
                _terminate(proc, signal.SIGKILL)
                proc.wait()
            raise
        finally:
            for out in self._logs.values():
                out.close()
            self._logs.clear()
