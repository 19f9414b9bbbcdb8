"""A real single-node Slurm cluster in a temporary folder, for the tests and for trying the Slurm
launcher by hand: munged, then slurmctld and slurmd from one slurm.conf, on free ports, as root.

    python tests/slurm_cluster.py start DIR     # prints: export SLURM_CONF=DIR/slurm.conf
    python tests/slurm_cluster.py stop DIR

The node has 2 CPUs; there is no accounting database (no sacct): finished jobs are written by
jobcomp/filetxt to DIR/jobcomp.log, and `scontrol show job` shows them for MinJobAge seconds.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# How long Slurm waits between a job's SIGTERM and its SIGKILL (KillWait): the grace a worker
# has to give its trial back. 30 s is Slurm's default; the tests keep it.
KILL_WAIT_S = 30


def missing() -> str | None:
    """Why no cluster can start here, or None."""
    for daemon in ("munged", "slurmctld", "slurmd", "sbatch"):
        if shutil.which(daemon) is None and not Path("/usr/sbin", daemon).exists():
            return f"{daemon} is not installed (apt-get install slurm-wlm munge)"
    if os.geteuid() != 0:
        return "a throw-away Slurm cluster runs its daemons as root (SlurmUser=root)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _daemon(name: str) -> str:
    return shutil.which(name) or f"/usr/sbin/{name}"


class SlurmCluster:
    """munged, slurmctld and slurmd in `dir`; `env` is what a client (sbatch, squeue) needs."""

    def __init__(self, directory: Path | None = None) -> None:
        self.dir = directory or Path(tempfile.mkdtemp(prefix="autorl-slurm-"))
        self.dir.mkdir(parents=True, exist_ok=True)
        self.conf = self.dir / "slurm.conf"
        self.node = socket.gethostname().split(".")[0]
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    @property
    def env(self) -> dict[str, str]:
        return {**os.environ, "SLURM_CONF": str(self.conf)}

    def start(self, timeout: float = 60.0) -> None:
        self._start_munge()
        self._write_conf()
        for d in ("state", "spool"):
            (self.dir / d).mkdir(exist_ok=True)
        self._spawn("slurmctld", [_daemon("slurmctld"), "-D", "-i", "-f", str(self.conf)])
        self._spawn("slurmd", [_daemon("slurmd"), "-D", "-f", str(self.conf), "-N", self.node])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            state = self.run("sinfo", "-h", "-o", "%T", check=False).stdout.strip()
            if state in ("idle", "mixed", "allocated"):
                return
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited with {p.returncode}:\n{self.logs()}")
            time.sleep(0.3)
        raise TimeoutError(f"the Slurm node did not come up in {timeout:.0f}s:\n{self.logs()}")

    def _start_munge(self) -> None:
        key = self.dir / "munge.key"
        key.write_bytes(secrets.token_bytes(1024))
        key.chmod(0o400)
        self.munge_socket = self.dir / "munge.socket"
        self._spawn(
            "munged",
            [
                _daemon("munged"),
                "--foreground",
                "--force",
                f"--key-file={key}",
                f"--socket={self.munge_socket}",
                f"--pid-file={self.dir / 'munged.pid'}",
                f"--log-file={self.dir / 'munged.log'}",
                f"--seed-file={self.dir / 'munged.seed'}",
            ],
        )
        deadline = time.monotonic() + 20
        while not self.munge_socket.exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"munged did not start:\n{self.logs()}")
            time.sleep(0.1)

    def _write_conf(self) -> None:
        d = self.dir
        lines = {
            "ClusterName": "autorltest",
            "SlurmctldHost": f"{self.node}(127.0.0.1)",
            "SlurmUser": "root",
            "SlurmdUser": "root",
            "SlurmctldPort": str(_free_port()),
            "SlurmdPort": str(_free_port()),
            "AuthType": "auth/munge",
            "CredType": "cred/munge",
            "AuthInfo": f"socket={self.munge_socket}",
            "StateSaveLocation": str(d / "state"),
            "SlurmdSpoolDir": str(d / "spool"),
            "SlurmctldPidFile": str(d / "slurmctld.pid"),
            "SlurmdPidFile": str(d / "slurmd.pid"),
            "SlurmctldLogFile": str(d / "slurmctld.log"),
            "SlurmdLogFile": str(d / "slurmd.log"),
            "ProctrackType": "proctrack/linuxproc",
            "TaskPlugin": "task/none",
            "SelectType": "select/cons_tres",
            "SelectTypeParameters": "CR_CPU",
            "MpiDefault": "none",
            "SwitchType": "switch/none",
            "JobAcctGatherType": "jobacct_gather/none",
            "AccountingStorageType": "accounting_storage/none",
            "JobCompType": "jobcomp/filetxt",
            "JobCompLoc": str(d / "jobcomp.log"),
            "ReturnToService": "2",
            "KillWait": str(KILL_WAIT_S),
            "MinJobAge": "600",
            "SchedulerParameters": "sched_interval=2",
            "NodeName": f"{self.node} NodeAddr=127.0.0.1 CPUs=2 RealMemory=2000 State=UNKNOWN",
            "PartitionName": "debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP",
        }
        self.conf.write_text("".join(f"{k}={v}\n" for k, v in lines.items()))

    def _spawn(self, name: str, cmd: list[str]) -> None:
        out = (self.dir / f"{name}.out").open("ab")
        self.procs[name] = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        out.close()

    def run(self, *cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        """A Slurm client command against this cluster."""
        return subprocess.run(
            list(cmd), env=self.env, capture_output=True, text=True, check=check, timeout=60
        )

    def logs(self) -> str:
        tails = []
        for name in ("munged.log", "slurmctld.log", "slurmd.log", "slurmctld.out", "slurmd.out"):
            path = self.dir / name
            if path.exists():
                text = path.read_text(errors="replace").splitlines()[-15:]
                tails.append(f"--- {name}\n" + "\n".join(text))
        return "\n".join(tails)

    def stop(self) -> None:
        """Cancel every job, then end the daemons (slurmd first)."""
        self.run("scancel", "--full", "--user=root", check=False)
        for proc in reversed(self.procs.values()):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
        self.procs.clear()


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("start", "stop"):
        print(__doc__, file=sys.stderr)
        return 2
    directory = Path(argv[1]).resolve()
    if argv[0] == "start":
        why = missing()
        if why:
            print(why, file=sys.stderr)
            return 1
        cluster = SlurmCluster(directory)
        cluster.start()
        pids = " ".join(str(p.pid) for p in cluster.procs.values())
        (directory / "pids").write_text(pids)
        print(f"export SLURM_CONF={cluster.conf}")
        return 0
    for pid in reversed((directory / "pids").read_text().split()):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(int(pid), signal.SIGTERM)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
