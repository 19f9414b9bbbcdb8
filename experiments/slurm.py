"""The `slurm` launcher: the workers as one Slurm array job.

`start` writes `<run>/slurm/workers.sbatch` and submits it once with `--array=0-(N-1)`; task i
runs one `autorl-worker` named `slurm-<array job id>_<i>` (the task's own id, kept across a
requeue, so a requeued task reopens its own outbox). The token goes in a file only its owner
can read (`<run>/slurm/token`, mode 0600) whose path the job's environment names
(AUTORL_TOKEN_FILE): it is on no command line and in no environment that `squeue`, `scontrol` or
`ps` shows, and sbatch is run without the caller's AUTORL_TOKEN. The run folder must be on a
file system the compute nodes see (it holds the token, the logs and the workers' outbox), and
this interpreter must run there too (a shared virtual environment).

`check` asks squeue (at most every few seconds) which tasks are still there: pending, running,
or requeued after a preemption (Slurm's own `--requeue`, on by default). A task that left the
queue while the run still needs it died early; with `--resubmit N` up to N such tasks are
submitted again (as one new array job per check), and when none is left the run stops with an
error. `stop` cancels every task (Slurm sends SIGTERM; each worker gives its trial back within
KillWait, 30 s by default) and waits until they are gone, while the server is still up.
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .launchers import Launcher, WorkerSpec
from .processes import ProcessError, log_tail

log = logging.getLogger("autorl.experiments")

# squeue states in which a task still counts (everything else: it left, or is leaving).
_LIVE_STATES = frozenset(
    {"PENDING", "CONFIGURING", "RUNNING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING"}
)
_SUSPENDED = frozenset({"SUSPENDED", "STOPPED"})


@dataclass
class SlurmOptions:
    partition: str | None = None
    time: str | None = None  # sbatch's --time: minutes, or [D-]HH:MM:SS
    cpus_per_task: int = 1
    gpus: str | None = None  # sbatch's --gpus-per-task: a count, or TYPE:COUNT
    account: str | None = None
    sbatch_args: list[str] = field(default_factory=list)
    resubmit: int = 0  # tasks that died early submitted again, at most this many in all
    requeue: bool = True  # Slurm requeues a preempted task itself
    poll_s: float = 5.0  # squeue at most this often
    cancel_wait_s: float = 90.0  # how long `stop` waits for the tasks to leave


class SlurmLauncher(Launcher):
    name = "slurm"
    remote = True

    def __init__(self, spec: WorkerSpec, options: SlurmOptions | None = None) -> None:
        self.spec = spec
        self.opts = options or SlurmOptions()
        self.dir = spec.run_dir / "slurm"
        self.jobs: list[str] = []  # every array job submitted, the first one first
        self.tasks: dict[int, str] = {}  # task index -> the array job that runs it now
        self.live: dict[str, str] = {}  # "<job>_<index>" -> squeue state, at the last look
        self.resubmitted = 0
        self._gone: set[int] = set()  # indices that died and were not submitted again
        self._last_look = 0.0
        self._stopped = False

    # --- the command line ------------------------------------------------------------------

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("Slurm (--launcher slurm)")
        g.add_argument("--partition", default=None, help="sbatch --partition")
        g.add_argument("--time", default=None, help="each task's time limit (sbatch --time)")
        g.add_argument(
            "--cpus-per-task",
            type=int,
            default=1,
            help="CPUs per worker (default 1; also its torch threads)",
        )
        g.add_argument("--gpus", default=None, help="GPUs per worker (sbatch --gpus-per-task)")
        g.add_argument("--account", default=None, help="sbatch --account")
        g.add_argument(
            "--sbatch-arg",
            action="append",
            default=[],
            metavar="ARG",
            help="any other sbatch argument, e.g. --sbatch-arg=--qos=short (repeatable)",
        )
        g.add_argument(
            "--resubmit",
            type=int,
            default=0,
            metavar="N",
            help="submit tasks that died early again, at most N in all (default 0)",
        )
        g.add_argument(
            "--no-requeue",
            dest="requeue",
            action="store_false",
            help="do not let Slurm requeue a preempted task (sbatch --no-requeue)",
        )

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SlurmOptions:
        return SlurmOptions(
            partition=args.partition,
            time=args.time,
            cpus_per_task=args.cpus_per_task,
            gpus=args.gpus,
            account=args.account,
            sbatch_args=list(args.sbatch_arg),
            resubmit=args.resubmit,
            requeue=args.requeue,
        )

    # --- submitting ------------------------------------------------------------------------

    def start(self) -> None:
        if shutil.which("sbatch") is None:
            raise ProcessError("--launcher slurm: sbatch is not on PATH (no Slurm client here)")
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.spec.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        self._write_token()
        self._write_script()
        self._submit(list(range(self.spec.count)))

    def _write_token(self) -> None:
        path = self.dir / "token"
        path.unlink(missing_ok=True)
        if self.spec.token is None:
            return
        # Created 0600: never readable by anyone else, not even for a moment.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(self.spec.token)

    def _write_script(self) -> None:
        worker = [
            sys.executable,
            "-m",
            "autorl.worker.cli",
            "--server",
            self.spec.server_url,
            "--outbox",
            str((self.spec.run_dir / "outbox").resolve()),
            "--poll-max",
            str(self.spec.poll_max_s),
            "--torch-threads",
            str(self.opts.cpus_per_task),
        ]
        token = self.dir / "token"
        lines = [
            "#!/bin/bash",
            "# Written by `autorl run --launcher slurm`: one autorl-worker per array task.",
            *(
                [f"export AUTORL_TOKEN_FILE={shlex.quote(str(token.resolve()))}"]
                if self.spec.token
                else []
            ),
            'export AUTORL_WORKER_ID="slurm-${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"',
            # exec: the worker is the batch step itself, so it gets Slurm's SIGTERM (a cancel,
            # the time limit, a preemption) and gives its trial back.
            "exec " + shlex.join(worker),
        ]
        self.script = self.dir / "workers.sbatch"
        self.script.write_text("\n".join(lines) + "\n")

    def sbatch_command(self, indices: list[int]) -> list[str]:
        o = self.opts
        cmd = ["sbatch", "--parsable", f"--array={_ranges(indices)}"]
        name = self.spec.run_dir.resolve().name
        cmd += [f"--job-name={name if name.startswith('autorl') else f'autorl-{name}'}"]
        logs = (self.spec.run_dir / "logs").resolve()
        cmd += [f"--output={logs}/slurm-%A_%a.log", "--open-mode=append"]
        cmd += [f"--cpus-per-task={o.cpus_per_task}", "--ntasks=1"]
        cmd += ["--requeue" if o.requeue else "--no-requeue"]
        for flag, value in (
            ("--partition", o.partition),
            ("--time", o.time),
            ("--gpus-per-task", o.gpus),
            ("--account", o.account),
        ):
            if value is not None:
                cmd.append(f"{flag}={value}")
        return [*cmd, *o.sbatch_args, str(self.script)]

    def _submit(self, indices: list[int]) -> str:
        # The caller's token stays out of the job's environment (sbatch exports all of it).
        env = {
            k: v for k, v in os.environ.items() if k not in ("AUTORL_TOKEN", "AUTORL_TOKEN_FILE")
        }
        cmd = self.sbatch_command(indices)
        try:
            out = subprocess.run(
                cmd, env=env, capture_output=True, text=True, timeout=60, check=False
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise ProcessError(f"sbatch failed: {exc}") from exc
        if out.returncode != 0:
            raise ProcessError(f"sbatch refused the workers: {out.stderr.strip() or out.stdout}")
        job = out.stdout.strip().split(";")[0]  # --parsable: "<id>[;<cluster>]"
        self.jobs.append(job)
        # For a person (or a runner killed outright): `scancel $(cat <run>/slurm/jobs)`.
        (self.dir / "jobs").write_text("\n".join(self.jobs) + "\n")
        for i in indices:
            self.tasks[i] = job
            self.live[f"{job}_{i}"] = "PENDING"
        log.info("submitted Slurm array job %s (tasks %s)", job, _ranges(indices))
        return job

    # --- watching --------------------------------------------------------------------------

    def check(self) -> None:
        if self._stopped or time.monotonic() - self._last_look < self.opts.poll_s:
            return
        self._last_look = time.monotonic()
        listed = self._squeue()
        if listed is None:
            return  # slurmctld is busy or away: look again later
        live = {t: s for t, s in listed.items() if s in _LIVE_STATES or s in _SUSPENDED}
        self.live = live
        died = [
            i for i, job in self.tasks.items() if f"{job}_{i}" not in live and i not in self._gone
        ]
        if not died:
            return
        again = died[: max(0, self.opts.resubmit - self.resubmitted)]
        for i in died:
            log.warning(
                "Slurm task %s_%d left the queue early:\n%s",
                self.tasks[i],
                i,
                log_tail(self._log_of(i), 10),
            )
        self._gone.update(i for i in died if i not in again)
        if again:
            self.resubmitted += len(again)
            self._submit(again)
        elif not self.live:
            raise ProcessError(
                f"every Slurm worker is gone (jobs {', '.join(self.jobs)}; "
                f"{self.resubmitted} resubmitted); see {self.spec.run_dir / 'logs'}"
            )

    def _log_of(self, index: int) -> Path:
        return self.spec.run_dir / "logs" / f"slurm-{self.tasks[index]}_{index}.log"

    def _squeue(self) -> dict[str, str] | None:
        """The state of each of our tasks squeue lists, by "<job>_<index>" (a cancelled one stays,
        COMPLETING, until its processes are gone); None if squeue failed."""
        cmd = ["squeue", "--noheader", "--array", f"--jobs={','.join(self.jobs)}"]
        cmd += ["--format=%i %T"]
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)
        except (OSError, subprocess.TimeoutExpired) as exc:
            log.warning("squeue failed (%s); looking again later", exc)
            return None
        if out.returncode != 0:
            if "Invalid job id" in out.stderr:  # every job finished and was purged
                return {}
            log.warning("squeue failed (%s); looking again later", out.stderr.strip())
            return None
        return dict(line.strip().partition(" ")[::2] for line in out.stdout.splitlines())

    def alive(self) -> list[str]:
        return [f"slurm-{t}" for t, state in self.live.items() if state == "RUNNING"]

    def describe(self) -> str:
        jobs = ", ".join(self.jobs) or "not submitted"
        return f"{self.spec.count} Slurm workers (job {jobs})"

    # --- stopping --------------------------------------------------------------------------

    def stop(self) -> None:
        if self._stopped or not self.jobs:
            self._stopped = True
            return
        self._stopped = True
        subprocess.run(["scancel", *self.jobs], capture_output=True, timeout=60, check=False)
        log.info("cancelled Slurm job(s) %s", ", ".join(self.jobs))
        deadline = time.monotonic() + self.opts.cancel_wait_s
        try:
            # The workers give their trials back on the SIGTERM; the server must still be up.
            while time.monotonic() < deadline:
                if self._squeue() == {}:
                    return
                time.sleep(1.0)
            log.warning("Slurm tasks still there after %.0fs", self.opts.cancel_wait_s)
        except KeyboardInterrupt:
            subprocess.run(
                ["scancel", "--signal=KILL", *self.jobs], capture_output=True, timeout=60
            )
            raise


def _ranges(indices: list[int]) -> str:
    """0,1,2,5 -> "0-2,5" (sbatch's --array syntax)."""
    out: list[str] = []
    ordered = sorted(indices)
    start = prev = ordered[0]
    for i in [*ordered[1:], None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if i is not None:
            start = prev = i
    return ",".join(out)
