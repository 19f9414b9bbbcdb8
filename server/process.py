"""`autorl server` as a child process on a free loopback port: one helper for `autorl run` (its
embedded server), the tests and the benches.

Needs only httpx and the standard library (no FastAPI, no torch), so a caller that only starts
a server imports nothing heavy. Each child runs in a session (process group) of its own: a
Ctrl-C at the terminal reaches the parent only, and `stop_process` signals the whole group.
"""

from __future__ import annotations

import contextlib
import ctypes
import ipaddress
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO

import httpx

__all__ = [
    "free_port",
    "is_loopback",
    "server_command",
    "server_env",
    "server_process",
    "spawn",
    "stop_process",
    "wait_http",
]


def is_loopback(host: str) -> bool:
    """Whether `host` (a name or an address) is this machine's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_http(
    url: str, *, timeout: float = 60.0, proc: subprocess.Popen[bytes] | None = None
) -> None:
    """Until `url` answers 200. RuntimeError if `proc` exits first, TimeoutError after `timeout`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before {url} answered")
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise TimeoutError(f"{url} did not answer within {timeout}s")


def stop_process(
    proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM, timeout: float = 20
) -> None:
    """`sig` to the process's group, then SIGKILL if it is still there after `timeout`."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


_PR_SET_PDEATHSIG = 1
# Looked up here, not in the child: after a fork only async-signal-safe work is wise.
_PRCTL = ctypes.CDLL(None).prctl if sys.platform.startswith("linux") else None


def _die_with_parent() -> None:
    """In the child, before exec (Linux): SIGTERM when the parent dies, even by SIGKILL, so that
    no server or worker outlives a runner that was killed outright. (Linux sends it when the
    thread that started the child ends, hence opt-in: only for children of a main thread.)"""
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGTERM)


def spawn(
    cmd: Sequence[str],
    *,
    out: IO[bytes] | None = None,
    env: Mapping[str, str] | None = None,
    cwd: Path | str | None = None,
    die_with_parent: bool = False,
) -> subprocess.Popen[bytes]:
    """`cmd` in a session of its own; its stdout and stderr to `out` (default: inherited)."""
    return subprocess.Popen(
        list(cmd),
        stdout=out,
        stderr=subprocess.STDOUT if out is not None else None,
        start_new_session=True,
        env=dict(env) if env is not None else None,
        cwd=cwd,
        preexec_fn=_die_with_parent if die_with_parent and _PRCTL is not None else None,
    )


def server_command(
    db_url: str,
    *,
    port: int,
    lease_seconds: float | None = None,
    log_level: str = "warning",
    extra: Sequence[str] = (),
    host: str = "127.0.0.1",
) -> list[str]:
    """The command line of `autorl server` on `host`:`port`, run by this interpreter. It holds
    no token: that goes in the child's environment (`server_env`), not in the process list."""
    cmd = [sys.executable, "-m", "autorl.cli.main", "server", "--db", db_url]
    cmd += ["--host", host, "--port", str(port), "--log-level", log_level]
    if lease_seconds is not None:
        cmd += ["--lease-seconds", str(lease_seconds)]
    return [*cmd, *extra]


def server_env(token: str | None, env: Mapping[str, str] | None = None) -> dict[str, str]:
    """This process's environment with `env` added and the server's token (or none) set."""
    out = {**os.environ, **(env or {})}
    out.pop("AUTORL_TOKEN_FILE", None)
    out["AUTORL_TOKEN"] = token or ""
    return out


@contextlib.contextmanager
def server_process(
    db_url: str,
    *,
    lease_seconds: float = 300,
    token: str | None = None,
    extra: Sequence[str] = (),
    port: int | None = None,
    env: Mapping[str, str] | None = None,
    timeout: float = 60.0,
) -> Iterator[str]:
    """`autorl server` in its own process until the block ends; yields its base URL.

    `env` is added to this process's environment. The server is stopped with SIGTERM (SIGKILL
    if it does not exit in 20 s) however the block ends.
    """
    port = port or free_port()
    cmd = server_command(db_url, port=port, lease_seconds=lease_seconds, extra=extra)
    proc = spawn(cmd, env=server_env(token, env))
    url = f"http://127.0.0.1:{port}"
    try:
        wait_http(url + "/healthz", proc=proc, timeout=timeout)
        yield url
    finally:
        stop_process(proc)
