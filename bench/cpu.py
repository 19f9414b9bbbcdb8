"""CPU seconds of the processes a bench starts, read from /proc (Linux; NaN elsewhere).

A server started by `server_process` leads a session of its own, with its designer process in
it, so the session's CPU time is the service's whole cost; the bench process's own is what the
simulated workers spent. On a shared 2-core machine these say where the cores went, which wall
times alone do not.
"""

from __future__ import annotations

import math
import os
import resource
from pathlib import Path

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _stat(pid_dir: Path) -> list[str] | None:
    try:
        raw = (pid_dir / "stat").read_text()
    except OSError:
        return None
    return raw[raw.rindex(")") + 2 :].split()  # the fields after "(comm)"


def server_pid(port: int) -> int | None:
    """The pid of the `autorl server` listening on `port` (found by its command line)."""
    for d in Path("/proc").glob("[0-9]*"):
        try:
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"server" in args and b"--port" in args and str(port).encode() in args:
            return int(d.name)
    return None


def session_cpu_s(sid: int | None) -> tuple[float, float]:
    """User + system CPU seconds of session `sid`'s leader (the server) and of the other live
    processes in it (its designer process)."""
    if sid is None or not Path("/proc").is_dir():
        return math.nan, math.nan
    leader = others = 0
    for d in Path("/proc").glob("[0-9]*"):
        fields = _stat(d)
        # fields[3] is the session; [11], [12] user and system ticks
        if fields is not None and int(fields[3]) == sid:
            ticks = int(fields[11]) + int(fields[12])
            if int(d.name) == sid:
                leader += ticks
            else:
                others += ticks
    return leader / _TICK, others / _TICK


def own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
