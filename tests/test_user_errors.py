"""Start-up and connection mistakes get one line a person can act on, with exit status 2 where
no waiting fixes them, never a traceback; and a command that only reads creates nothing.

The CLI runs in this process (`autorl.cli.main.main`), against one real server process for the
checks that need one; the worker runs as a real `autorl-worker` process."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

from autorl.cli import options
from autorl.cli.main import main
from autorl.client import Client
from helpers import free_port, server_process, stop_process


@pytest.fixture(scope="module")
def url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    db = f"sqlite:///{tmp_path_factory.mktemp('errors') / 'autorl.db'}"
    with server_process(db) as base:
        yield base


def one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], status: int, *expected: str
) -> str:
    """Run `autorl ARGV`: it exits with `status` and says one line on stderr holding each of
    `expected`, with no traceback."""
    with threadpool_limits(limits=None):  # `autorl server` pins BLAS for good in its process
        got = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert got == status, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def test_server_settings_and_databases(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    err = one_line(capsys, ["server", "--port", "99999"], 2)
    assert err == "autorl server: --port: must be 1..65535 (got 99999)"
    with monkeypatch.context() as env:
        env.setenv("AUTORL_LEASE_SECONDS", "abc")
        err = one_line(capsys, ["server"], 2)
        assert err == "autorl server: AUTORL_LEASE_SECONDS: must be a number > 0 (got 'abc')"
    with monkeypatch.context() as env:  # (--token would add a warning line: it shows in ps)
        env.setenv("AUTORL_TOKEN", "short-secret")
        err = one_line(capsys, ["server"], 2, "AUTORL_TOKEN:", "16 characters")
        assert "short-secret" not in err  # a secret is never echoed
    one_line(
        capsys,
        ["server", "--db", "mysql://x/y"],
        2,
        "unsupported database mysql://x/y",
        "sqlite:///PATH",
        "postgresql://",
    )
    down = f"postgresql://autorl:hunter2@127.0.0.1:{free_port()}/autorl"
    err = one_line(capsys, ["server", "--db", down], 2, "cannot connect to the database")
    assert "***" in err and "hunter2" not in err
    assert list(tmp_path.iterdir()) == []  # none of these made a database


def test_reads_create_nothing(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    one_line(capsys, ["db", "current", "--db", "nonexist.db"], 2, "no SQLite database at")
    missing = tmp_path / "nonexistent" / "dir" / "x.db"
    one_line(capsys, ["db", "current", "--db", f"sqlite:///{missing}"], 2, "nothing was created")
    assert list(tmp_path.iterdir()) == []
    assert main(["db", "upgrade", "--db", "made.db"]) == 0  # the command that writes, writes
    assert main(["db", "current", "--db", "made.db"]) == 0
    assert re.search(r"database revision: (\w+) \(code head: \1\)", capsys.readouterr().out)


def test_wrong_server_urls_are_refused_at_once(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    bare = url.removeprefix("http://")
    t0 = time.monotonic()
    one_line(capsys, ["status", "--server", bare], 2, "--server", f"e.g. {url}")
    one_line(capsys, ["run", "--server", bare, "--detach"], 2, f"e.g. {url}")
    one_line(
        capsys, ["study", "list", "--server", f"{url}/api/v1"], 2, f"give the base URL, {url},"
    )
    assert time.monotonic() - t0 < 10  # no retries: nothing to wait for
    assert main(["study", "list", "--server", url]) == 0


def test_answers_that_say_what_to_do(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status", "--server", url]) == 0
    out = capsys.readouterr().out
    assert "None" not in out and "no suggestions made yet" in " ".join(out.split()), out
    create = ["study", "create", "--name", "twice", "--trials", "2", "--server", url]
    assert main(create) == 0
    capsys.readouterr()
    one_line(capsys, [*create[:-2], "--train-steps", "999", "--server", url], 1, "--name")
    one_line(
        capsys,
        [*create, "--early-stopping", "median", "--train-steps", "2048", "--eval-interval", "5000"],
        2,
        "eval_interval=5000 > train_steps=2048",
    )
    assert main(["study", "delete", "twice", "--server", url]) == 0  # no work for the workers


def test_hints_at_a_local_run(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Right after `autorl run`, a trial or report of the run folder is what was meant: the
    answer names --run and the run folders there."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("AUTORL_SERVER", raising=False)
    # Nothing listens on the default server's port here (a port of our own, not 8765: this
    # machine may run one).
    monkeypatch.setattr(options, "DEFAULT_SERVER", f"http://127.0.0.1:{free_port()}")
    (tmp_path / "autorl-runs" / "quick").mkdir(parents=True)
    (tmp_path / "autorl-runs" / "quick" / "autorl.db").touch()
    t0 = time.monotonic()
    one_line(capsys, ["report", "autorl-runs/nosuch"], 2, "no run folder", "autorl-runs/quick")
    assert time.monotonic() - t0 < 5  # a path: not looked up on a server
    one_line(capsys, ["evaluate", "quick-hp"], 1, "cannot reach", "--run", "autorl-runs/quick")


def worker(url: str, tmp: Path, *argv: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "XDG_STATE_HOME": str(tmp / "state")}
    return subprocess.Popen(
        [sys.executable, "-m", "autorl.worker.cli", "--server", url, "--poll-max", "1", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,  # its own process group: stop_process ends it and its children
    )


def test_the_worker_refuses_a_wrong_server_and_retries_a_down_one(url: str, tmp_path: Path) -> None:
    for wrong, form in ((url.removeprefix("http://"), f"e.g. {url}"), (f"{url}/api/v1", url)):
        w = worker(wrong, tmp_path)
        out = w.communicate(timeout=60)[0].decode()
        assert w.returncode == 2, out
        assert form in out and "Traceback" not in out
    down = worker(f"http://127.0.0.1:{free_port()}", tmp_path, "--exit-when-idle")
    try:
        time.sleep(3)
        assert down.poll() is None  # a server that is down: it waits for it
    finally:
        stop_process(down)


def test_exit_when_idle_leaves_what_others_hold(url: str, tmp_path: Path) -> None:
    """Every trial of the study is leased: the worker stays while the holder shows no sign of
    life (its trial would come back when the lease expires), and leaves once the holder renews
    its lease, although the study is still running."""
    with Client(url) as c:
        c.create_study(
            {
                "name": "held",
                "algorithm": "random",
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
                "max_trials": 1,
                "executor": "autorl-worker",
            }
        )
        work = c.work("holder", ["autorl-worker"])
        assert work is not None
        w = worker(url, tmp_path, "--exit-when-idle", "--worker-id", "idle")
        try:
            time.sleep(4)  # several polls, no heartbeat
            assert w.poll() is None
            deadline = time.monotonic() + 60
            while w.poll() is None and time.monotonic() < deadline:
                c.heartbeat(work.trial.id, "holder")
                time.sleep(0.3)
            out = w.communicate(timeout=10)[0].decode()
        finally:
            stop_process(w)
        assert w.returncode == 0 and "no work left" in out, out
        assert c.get_trial(work.trial.id).state == "active"
        assert c.get_study(work.study.id).state == "running"
