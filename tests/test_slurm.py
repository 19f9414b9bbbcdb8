"""Workers on a real Slurm: a single-node cluster started here (tests/slurm_cluster.py: munged,
slurmctld and slurmd, the node with 2 CPUs), real `autorl-worker` processes in array jobs,
real PPO training on tiny budgets.

An experiment runs to its report with `--launcher slurm` and its leftover tasks are cancelled at
the end; the example sbatch script, submitted by hand, finishes a reward study; `scancel` of
one task in the middle of a trial gives the trial back and the other task finishes it; Slurm's
time-limit signal makes the worker give its trial back within the grace, and the task that
left is submitted again and picks the trial up; the token shows in no `squeue -o %all`,
`scontrol` or `ps` output. Skipped, with the reason, where Slurm is not installed.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from slurm_cluster import KILL_WAIT_S, SlurmCluster, missing
from test_experiment import trials_by_study, write_tiny
from test_worker import create

from autorl.client import Client
from autorl.experiments.launchers import WorkerSpec
from autorl.experiments.slurm import SlurmLauncher, SlurmOptions
from helpers import ROOT, server_process

pytestmark = pytest.mark.slow

TOKEN = "slurm-test-token-" + "x7Q2" * 8


@pytest.fixture(scope="session")
def slurm() -> Iterator[SlurmCluster]:
    why = missing()
    if why is not None:
        pytest.skip(f"no Slurm here: {why}")
    cluster = SlurmCluster()
    cluster.start()
    before = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = str(cluster.conf)  # for the launcher's sbatch, squeue, scancel
    try:
        yield cluster
    finally:
        cluster.stop()
        if before is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = before


def wait_for(what: str, predicate: Callable[[], Any], timeout: float = 120) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")


def reward_study(url: str, **kw: Any) -> int:
    """A tiny reward study (a few hundred PPO steps per trial) on the token's server."""
    return create(url, TOKEN, **{"hyperparameters": {"n_steps": 16, "batch_size": 64}, **kw})


def job_states(cluster: SlurmCluster, job: str) -> dict[str, str]:
    """Each task's JobState and ExitCode (scontrol keeps finished jobs for MinJobAge)."""
    text = cluster.run("scontrol", "--oneliner", "show", "job", job).stdout
    states = {}
    for line in text.splitlines():
        task = re.search(r"ArrayTaskId=(\d+)", line)
        state = re.search(r"JobState=(\w+)", line)
        code = re.search(r"ExitCode=(\S+)", line)
        if task and state and code:
            states[task.group(1)] = f"{state.group(1)} {code.group(1)}"
    return states


def worker_pids(folder: Path) -> list[int]:
    """The workers whose outbox is under `folder` (others may run on this machine)."""
    out = subprocess.run(["ps", "-eww", "-o", "pid=,args="], capture_output=True, text=True)
    return [
        int(line.split(None, 1)[0])
        for line in out.stdout.splitlines()
        if "autorl" in line and "worker" in line and f"--outbox {folder}" in line
    ]


def assert_token_hidden(cluster: SlurmCluster, job: str, token: str, folder: Path) -> None:
    """The token is in no command line (ps), in no worker's environment (ps e), and nowhere in
    what Slurm shows of the job (squeue -o %all, scontrol show job, the batch script)."""
    pids = worker_pids(folder)
    assert pids, "no worker process is running"
    shown = {
        "ps": subprocess.run(["ps", "-eww", "-o", "args="], capture_output=True, text=True).stdout,
        "ps e": subprocess.run(
            ["ps", "eww", "-o", "args=", "-p", ",".join(map(str, pids))],
            capture_output=True,
            text=True,
        ).stdout,
        "squeue": cluster.run("squeue", "--array", "-o", "%all").stdout,
        "scontrol": cluster.run("scontrol", "-dd", "show", "job", job).stdout,
        "script": cluster.run("scontrol", "write", "batch_script", job, "-").stdout,
    }
    assert "AUTORL_TOKEN_FILE" in shown["ps e"]  # the workers' environments were read
    assert "exec " in shown["script"] and job in shown["squeue"]
    leaks = [name for name, text in shown.items() if token in text]
    assert not leaks, f"the token shows in {leaks}"


def launcher(url: str, run: Path, count: int, **options: Any) -> SlurmLauncher:
    spec = WorkerSpec(url, count, run, token=TOKEN, poll_max_s=1.0)
    return SlurmLauncher(spec, SlurmOptions(poll_s=0.5, **options))


def test_an_experiment_runs_to_its_report_on_slurm_and_its_tasks_are_cancelled(
    slurm: SlurmCluster, tmp_path: Path
) -> None:
    exp = write_tiny(tmp_path / "tiny.toml", "slurm-tiny", trials=2, ht_seeds=1)
    run = tmp_path / "run"
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state"), "AUTORL_TOKEN": ""}
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "autorl.cli.main", "run", str(exp), "--out", str(run)),
            *("--launcher", "slurm", "--workers", "2", "--plain", "--time", "10"),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        job = wait_for("the array job", lambda: _read(run / "slurm" / "jobs"), 60).split()[0]
        wait_for("two running workers", lambda: len(worker_pids(run)) == 2, 60)
        token = (run / "slurm" / "token").read_text()
        assert (run / "slurm" / "token").stat().st_mode & 0o777 == 0o600
        assert_token_hidden(slurm, job, token, run)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert (run / "report.json").exists() and "2 Slurm workers (job" in out
    trials = [t for ts in trials_by_study(run / "autorl.db").values() for t in ts]
    assert len(trials) == 5 and {t["state"] for t in trials} == {"completed"}
    # The experiment's end cancelled both tasks (they were polling for work) and waited for
    # them to leave before the server stopped.
    assert job_states(slurm, job) == {"0": "CANCELLED 0:0", "1": "CANCELLED 0:0"}
    assert not slurm.run("squeue", "--noheader", f"--jobs={job}", check=False).stdout.strip()


def _read(path: Path) -> str:
    return path.read_text() if path.exists() else ""


def test_the_example_script_finishes_a_reward_study(slurm: SlurmCluster, tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'autorl.db'}"
    with server_process(db, env={"AUTORL_TOKEN": TOKEN}) as url:
        study = reward_study(url)
        token_file = tmp_path / "token"
        token_file.write_text(TOKEN)
        token_file.chmod(0o600)
        env = {
            **{k: v for k, v in os.environ.items() if k != "AUTORL_TOKEN"},
            "AUTORL_SERVER": url,
            "AUTORL_TOKEN_FILE": str(token_file),
            "AUTORL_WORKER": str(Path(sys.executable).parent / "autorl-worker"),
            "MUJOCO_GL": "egl",
        }
        out = subprocess.run(
            [
                *("sbatch", "--parsable", "--array=0-1", f"--chdir={tmp_path}"),
                *(str(ROOT / "examples" / "slurm" / "workers.sbatch"), "--exit-when-idle"),
                *("--poll-max", "1"),
            ],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        job = out.stdout.strip()
        wait_for("running workers", lambda: worker_pids(tmp_path), 60)
        assert_token_hidden(slurm, job, TOKEN, tmp_path)
        done = wait_for(
            "both tasks to exit",
            lambda: job_states(slurm, job) if _finished(job_states(slurm, job)) else None,
            240,
        )
        assert done == {"0": "COMPLETED 0:0", "1": "COMPLETED 0:0"}, _logs(tmp_path)
        with Client(url, token=TOKEN) as c:
            assert c.get_study(study).state == "completed"
            trials = c.all_trials(study)
            assert [t.state for t in trials] == ["completed", "completed"]
            assert {t.worker_id for t in trials} <= {f"slurm-{job}_0", f"slurm-{job}_1"}
            assert all(t.attempt == 1 and t.has_artifact for t in trials)


def _finished(states: dict[str, str]) -> bool:
    going = ("PENDING", "CONFIGURING", "RUNNING", "COMPLETING")
    return bool(states) and all(s.split()[0] not in going for s in states.values())


def _logs(folder: Path) -> str:
    return "\n".join(p.read_text()[-2000:] for p in sorted(folder.glob("*.log")))


def test_scancel_of_a_task_mid_trial_hands_the_trial_to_the_other(
    slurm: SlurmCluster, tmp_path: Path
) -> None:
    db = f"sqlite:///{tmp_path / 'autorl.db'}"
    with server_process(db, env={"AUTORL_TOKEN": TOKEN}) as url, Client(url, token=TOKEN) as c:
        # One trial, two workers: one trains it, the other polls.
        study = reward_study(url, trials=1, parallel=1, train_steps=1500, eval_interval=250)
        workers = launcher(url, tmp_path / "run", 2)
        workers.start()
        try:
            (job,) = workers.jobs
            (trial,) = c.all_trials(study)

            def training() -> str | None:
                workers.check()
                t = c.get_trial(trial.id)
                return t.worker_id if t.state == "active" and t.measurements else None

            holder = wait_for("a trial in the middle of its training", training, 120)
            index = holder.rsplit("_", 1)[1]
            t0 = time.monotonic()
            slurm.run("scancel", f"{job}_{index}")
            gone = wait_for(
                "the cancelled task to leave",
                lambda: f"{job}_{index}" not in _listed(slurm, job),
                KILL_WAIT_S + 10,
            )
            left_after = time.monotonic() - t0
            assert gone and left_after < KILL_WAIT_S  # gone on the SIGTERM, not the SIGKILL
            log = (tmp_path / "run" / "logs" / f"slurm-{job}_{index}.log").read_text()
            assert "giving it back" in log

            def finished() -> Any:
                workers.check()  # notes the task that left; the other goes on
                t = c.get_trial(trial.id)
                return t if t.state == "completed" else None

            done = wait_for("the other task to finish the trial", finished, 180)
            other = f"slurm-{job}_{1 - int(index)}"
            assert done.worker_id == other and done.attempt == 2
            assert workers.alive() == [other]
        finally:
            workers.stop()
        assert job_states(slurm, job)[str(1 - int(index))] == "CANCELLED 0:0"


def _listed(cluster: SlurmCluster, job: str) -> str:
    return cluster.run("squeue", "--noheader", "--array", f"--jobs={job}", "-o", "%i").stdout


def test_the_time_limit_signal_gives_the_trial_back_and_a_resubmitted_task_takes_it(
    slurm: SlurmCluster, tmp_path: Path
) -> None:
    db = f"sqlite:///{tmp_path / 'autorl.db'}"
    with server_process(db, env={"AUTORL_TOKEN": TOKEN}) as url, Client(url, token=TOKEN) as c:
        study = reward_study(url, trials=1, parallel=1, train_steps=200_000, eval_interval=250)
        workers = launcher(url, tmp_path / "run", 1, time="10", resubmit=1)
        workers.start()
        try:
            (first,) = workers.jobs
            (trial,) = c.all_trials(study)

            def training() -> bool:
                t = c.get_trial(trial.id)
                return t.state == "active" and bool(t.measurements)

            wait_for("training", training, 120)
            # The limit cut to one minute, as if the job had asked for that: slurmctld's own
            # timer (it looks every 30 s) then ends it as at any time limit: SIGTERM, and the
            # SIGKILL KillWait later.
            slurm.run("scontrol", "update", f"JobId={first}_0", "TimeLimit=1")
            back = wait_for(
                "the trial given back",
                lambda: (t := c.get_trial(trial.id)).state == "queued" and t,
                100,
            )
            assert back.attempt == 1  # given back: an expiry would take the 300 s lease
            wait_for("the task to end", lambda: _finished(job_states(slurm, first)), 30)
            assert job_states(slurm, first) == {"0": "TIMEOUT 0:0"}  # it exited, unkilled
            log = (tmp_path / "run" / "logs" / f"slurm-{first}_0.log").read_text()
            assert "DUE TO TIME LIMIT" in log
            signalled, released = _stamp(log, "signal 15"), _stamp(log, "giving it back")
            assert 0 <= released - signalled < KILL_WAIT_S

            def resubmitted() -> Any:
                workers.check()  # the task left early: it is submitted again
                t = c.get_trial(trial.id)
                return t if len(workers.jobs) == 2 and t.state == "active" else None

            again = wait_for("a resubmitted task to pick the trial up", resubmitted, 120)
            assert again.attempt == 2 and again.worker_id == f"slurm-{workers.jobs[1]}_0"
        finally:
            workers.stop()
        assert job_states(slurm, workers.jobs[1]) == {"0": "CANCELLED 0:0"}
        assert c.get_trial(trial.id).state == "queued"  # given back on the cancel too


def _stamp(log: str, text: str) -> float:
    """The time of the first log line with `text` (the worker's asctime), in seconds."""
    from datetime import datetime

    line = next(line for line in log.splitlines() if text in line)
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def test_what_sbatch_refuses_is_one_line_and_nothing_is_left(
    slurm: SlurmCluster, tmp_path: Path
) -> None:
    db = f"sqlite:///{tmp_path / 'autorl.db'}"
    with server_process(db, env={"AUTORL_TOKEN": TOKEN}) as url:
        study = reward_study(url, trials=1, parallel=1)
        launch = [sys.executable, "-m", "autorl.cli.main", "workers", "launch", "--server", url]
        env = {**os.environ, "AUTORL_TOKEN": TOKEN}
        out = subprocess.run(
            [*launch, "-n", "2", "--launcher", "slurm", "--partition", "nosuch"],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 2
        assert out.stderr.startswith("autorl workers launch: sbatch refused the workers: ")
        assert "invalid partition" in out.stderr and "Traceback" not in out.stderr
        none = subprocess.run(
            [*launch, "-n", "0", "--launcher", "slurm"],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert none.returncode == 2 and "-n must be at least 1" in none.stderr
        with Client(url, token=TOKEN) as c:
            assert c.get_study(study).counts == {"queued": 1}
    assert not slurm.run("squeue", "--noheader", "--name=autorl-workers").stdout.strip()
