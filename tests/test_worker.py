"""`autorl-worker` processes against a real server: real SB3 training on tiny budgets, and the
faults a worker must survive (SIGKILL, SIGTERM, a server restart, a diverged run, a bad config).
The outbox and the heartbeat thread are also tried alone against a stand-in for the client, for
the faults a live server cannot be made to show on cue."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import pytest

from autorl.client import Client, Conflict, Invalid, ServerUnavailable, UnexpectedResponse
from autorl.client.models import Lease, Trial
from autorl.rl.studies import build_study_spec
from autorl.worker.loop import Interrupted, _Follower, first_beat
from autorl.worker.outbox import Outbox, OutboxInUse, Point, Result, adopt_orphans
from autorl.worker.training import train
from helpers import ROOT, free_port, server_process, stop_process

pytestmark = pytest.mark.slow


def create(url: str, token: str | None = None, **kw: Any) -> int:
    """A reward study on Hopper with a tiny budget (`kw` overrides), with its seed trials."""
    args: dict[str, Any] = {
        "task": "Hopper-v5",
        "algorithm": "ppo",
        "search": "reward",
        "objective": "task",
        "train_steps": 256,
        "eval_episodes": 2,
        "trials": 2,
        "parallel": 2,
        "seed": 0,
    }
    args.update(kw)
    spec, seeds = build_study_spec(**args)
    with Client(url, token=token) as c:
        study = c.create_study(spec)
        for body in seeds:
            c.add_trial(study.id, body["parameters"])
        return study.id


def start_worker(
    url: str,
    tmp: Path,
    name: str,
    *extra: str,
    log_name: str | None = None,
    outbox: bool = True,
    env: dict[str, str] | None = None,
) -> subprocess.Popen:
    """`autorl-worker` as `name`, logging to tmp/<log_name or name>.log, its outbox in
    tmp/outbox-<name>/<name>; with `outbox` False, under the default root ($XDG_STATE_HOME: give
    `env`)."""
    log = open(tmp / f"{log_name or name}.log", "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "autorl.worker.cli",
            "--server",
            url,
            "--worker-id",
            name,
            *(("--outbox", str(tmp / f"outbox-{name}")) if outbox else ()),
            "--poll-max",
            "1",
            "--device",
            "cpu",
            *extra,
        ],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env={**os.environ, "MUJOCO_GL": "egl", **(env or {})},
    )


def wait_for(predicate: Callable[[], Any], timeout: float = 120, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except Exception:  # the server may be restarting
            value = None
        if value:
            return value
        time.sleep(0.2)
    raise TimeoutError(f"timed out waiting for {what}")


def test_two_workers_complete_a_study(sqlite_url: str, tmp_path: Path) -> None:
    with server_process(sqlite_url) as url, Client(url) as c:
        study = create(url, trials=6, parallel=2, eval_interval=128)
        untouched = c.create_study(
            {
                "name": "client-driven",
                "algorithm": "random",
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
            }
        )
        workers = [start_worker(url, tmp_path, f"w{i}", "--exit-when-idle") for i in range(2)]
        for w in workers:
            assert w.wait(timeout=300) == 0
        trials = c.all_trials(study)
        assert c.get_study(study).state == "completed"
        assert [t.state for t in trials] == ["completed"] * 6
        assert {t.worker_id for t in trials} == {"w0", "w1"}
        assert trials[0].is_seed and set(trials[0].parameters.values()) == {1.0}
        for t in trials:
            m = t.metrics or {}
            assert {
                "fitness",
                "task_objective_mean",
                "standard_return_mean",
                "train_steps",
                "steps_per_second",
                "wall_time_s",
            } <= set(m)
            assert m["fitness"] == m["task_objective_mean"]
            assert t.has_artifact and t.attempt == 1
        assert c.get_trial(trials[0].id).measurements  # the learning curve
        assert c.get_study(untouched.id).counts == {}
        # One round trip per trial: each result rode on the request for the next trial, but
        # the last of each worker (it found no work after it, and exited).
        completes = _requests(url, "/api/v1/trials/{trial_id}/complete")
        works = _requests(url, "/api/v1/work")
        assert completes == 0 and works >= 6


def _requests(url: str, route: str) -> float:
    """How many POSTs to `route` the server answered, from its /metrics."""
    import httpx
    from prometheus_client.parser import text_string_to_metric_families

    text = httpx.get(url + "/metrics").text
    return sum(
        sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
        if sample.name == "autorl_http_requests_total"
        and sample.labels.get("route") == route
        and sample.labels.get("method") == "POST"
    )


def test_sigkilled_worker_trial_is_finished_by_another(sqlite_url: str, tmp_path: Path) -> None:
    with server_process(sqlite_url, lease_seconds=3) as url, Client(url) as c:
        study = create(url, trials=1, parallel=1, train_steps=6000, eval_interval=500)
        a = start_worker(url, tmp_path, "doomed")
        trial = wait_for(
            lambda: next(
                iter(t for t in c.all_trials(study) if c.get_trial(t.id).measurements), None
            ),
            what="a measurement from the first worker",
        )
        os.killpg(a.pid, signal.SIGKILL)
        a.wait()
        b = start_worker(url, tmp_path, "rescuer", "--exit-when-idle")
        assert b.wait(timeout=300) == 0
        done = c.get_trial(trial.id)
        assert done.state == "completed" and done.worker_id == "rescuer" and done.attempt == 2
        assert done.parameters == trial.parameters


def test_sigterm_gives_the_trial_back(sqlite_url: str, tmp_path: Path) -> None:
    with server_process(sqlite_url) as url, Client(url) as c:
        study = create(url, trials=1, parallel=1, train_steps=200_000, eval_interval=500)
        w = start_worker(url, tmp_path, "leaving")
        wait_for(lambda: c.get_study(study).counts.get("active"), what="an active trial")
        wait_for(
            lambda: (
                c.all_trials(study)[0].state == "active"
                and c.get_trial(c.all_trials(study)[0].id).measurements
            ),
            what="training",
        )
        t0 = time.monotonic()
        os.killpg(w.pid, signal.SIGTERM)
        assert w.wait(timeout=30) == 0
        assert time.monotonic() - t0 < 30
        (trial,) = c.all_trials(study)
        assert trial.state == "queued" and trial.attempt == 1
        work = c.work("next-worker", ["autorl-worker"])
        assert work is not None and work.trial.id == trial.id and work.trial.attempt == 2


def test_result_survives_a_server_restart(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'restart.db'}"
    port = free_port()
    with server_process(db, port=port) as url:
        study = create(url, trials=1, parallel=1, train_steps=6000, eval_interval=1000)
        w = start_worker(url, tmp_path, "patient", "--exit-when-idle")
        with Client(url) as c:
            wait_for(lambda: c.get_study(study).counts.get("active"), what="an active trial")
    # The server is down while the worker trains and finishes: the result waits on disk.
    outbox = tmp_path / "outbox-patient" / "patient"
    wait_for(lambda: list(outbox.glob("trial-*.json")), timeout=180, what="the result on disk")
    time.sleep(1)
    with server_process(db, port=port) as url, Client(url) as c:
        assert w.wait(timeout=180) == 0
        (trial,) = c.all_trials(study)
        assert trial.state == "completed" and trial.attempt == 1 and trial.has_artifact
    assert not list(outbox.glob("trial-*"))


def test_diverged_and_invalid_trials_are_infeasible(sqlite_url: str, tmp_path: Path) -> None:
    with server_process(sqlite_url) as url, Client(url) as c:
        bad = c.create_study(
            {
                "name": "bad-config",
                "algorithm": "random",
                "max_trials": 1,
                "executor": "autorl-worker",
                "config": {"task": "Nope-v9", "algorithm": "ppo"},
            }
        )
        nan = create(
            url,
            task="Walker2d-v5",
            search="none",
            trials=1,
            parallel=1,
            train_steps=2000,
            hyperparameters={"learning_rate": 1e6},
            name="nan",
        )
        w = start_worker(url, tmp_path, "sturdy", "--exit-when-idle")
        assert w.wait(timeout=300) == 0
        (t_bad,) = c.all_trials(bad.id)
        (t_nan,) = c.all_trials(nan)
        assert t_bad.state == "infeasible" and "Nope-v9" in (t_bad.infeasible_reason or "")
        assert t_nan.state == "infeasible" and "diverged" in (t_nan.infeasible_reason or "")


def test_stop_study_stops_training_early(sqlite_url: str, tmp_path: Path) -> None:
    with server_process(sqlite_url, lease_seconds=4) as url, Client(url) as c:
        study = create(url, trials=1, parallel=1, train_steps=200_000, eval_interval=500)
        w = start_worker(url, tmp_path, "obedient", "--exit-when-idle")
        wait_for(lambda: c.get_trial(c.all_trials(study)[0].id).measurements, what="training")
        c.stop_study(study)
        assert w.wait(timeout=120) == 0
        (trial,) = c.all_trials(study)
        assert trial.state == "completed" and trial.metrics is not None
        assert trial.metrics["study_stopped"] == 1.0
        assert trial.metrics["stopped_early"] == 0.0  # the study's stop, not a rule's
        assert trial.metrics["train_steps"] < 200_000
    stop_process(w)


# --- the parts alone ------------------------------------------------------------------------


class FakeClient:
    """The calls the outbox and the follower make, with faults on cue: `down` calls fail as if
    the server were away; `stop` answers should_stop; `taken` answers that another worker holds
    the trial."""

    def __init__(self, *, down: int = 0, stop: bool = False, taken: bool = False) -> None:
        self.down, self.stop, self.taken = down, stop, taken
        self.invalid = False
        # 200s whose answer does not fit, one per completion: "html", or the JSON object.
        self.odd_answer: list[object] = []
        self.refuses_artifact = False  # the server will not take the policy (see Outbox._post)
        self.conflict_on_complete = False  # another worker took the trial over
        self.calls: list[tuple[str, int]] = []
        self.completed: set[int] = set()

    def _call(self, name: str, trial_id: int) -> Lease:
        if self.down > 0:
            self.down -= 1
            raise ServerUnavailable("connection refused")
        if self.taken:
            raise Conflict(409, "leased to another worker")
        self.calls.append((name, trial_id))
        expires = datetime.now(timezone.utc) + timedelta(seconds=2)
        return Lease(should_stop=self.stop, lease_expires_at=expires)

    def work(self, worker_id: str, executors: Any, *, finished: Any = None) -> str | None:
        """Completes `finished` as `complete` would, then answers "next trial"."""
        if finished is not None:
            self.complete(
                finished["trial_id"],
                worker_id,
                finished.get("metrics"),
                infeasible_reason=finished.get("infeasible_reason"),
            )
            self.calls[-1] = ("work+complete", finished["trial_id"])
        else:
            self._call("work", 0)
        return "next trial"

    def heartbeat(self, trial_id: int, worker_id: str, **kw: Any) -> Lease:
        return self._call("heartbeat", trial_id)

    def release(self, trial_id: int, worker_id: str) -> Lease:
        return self._call("release", trial_id)

    def add_measurement(
        self, trial_id: int, worker_id: str, step: int, metrics: Any, **kw: Any
    ) -> Lease:
        return self._call(f"measurement {step}", trial_id)

    def upload_artifact(self, trial_id: int, worker_id: str, data: bytes, **kw: Any) -> None:
        if self.refuses_artifact:
            raise Conflict(409, "trial 1 is completed: a finished trial's policy cannot change")
        self._call("upload", trial_id)

    def complete(self, trial_id: int, worker_id: str, metrics: Any, **kw: Any) -> None:
        if self.invalid:
            raise Invalid(422, "metrics lack the study's objective")
        if self.conflict_on_complete:
            raise Conflict(409, "trial 4 is leased to another worker")
        odd = self.odd_answer.pop(0) if self.odd_answer else None
        if odd == "html":  # a proxy's page: the server never saw the call
            raise UnexpectedResponse("POST .../complete: not JSON", "body", None)
        self._call("complete", trial_id)
        self.completed.add(trial_id)
        if odd is not None:
            raise UnexpectedResponse("POST .../complete: does not fit", "metrics", odd)


def test_the_outbox_keeps_results_until_the_server_takes_them(tmp_path: Path) -> None:
    box = Outbox(tmp_path / "box")
    box.put(Result(1, "host/w:1", metrics={"fitness": 1.0}), b"policy")
    box.put(Result(2, "host/w:1", infeasible_reason="diverged: NaN"), None)
    with pytest.raises(ServerUnavailable):
        box.deliver(FakeClient(down=99))  # type: ignore[arg-type]
    assert len(box.pending()) == 2
    back = FakeClient()
    back.refuses_artifact = True  # a policy refused: the completion still goes, alone
    assert box.deliver(back) == 2  # type: ignore[arg-type]
    assert back.calls == [("complete", 1), ("complete", 2)]
    assert sorted(p.name for p in box.dir.iterdir()) == [".autorl-outbox", ".lock"]

    box.put(Result(3, "w", metrics={"nope": 1.0}), None)
    rejecting = FakeClient()
    rejecting.invalid = True
    assert box.deliver(rejecting) == 1  # type: ignore[arg-type]
    assert not box.pending() and (box.dir / "trial-3-w.rejected").exists()

    # A 200 whose answer does not fit: taken if it is a JSON object, else tried again.
    box.put(Result(4, "w", metrics={"fitness": 1.0}), None)
    odd = FakeClient()
    odd.odd_answer = ["html", {"id": 4, "metrics": {"fitness": None}}]
    with pytest.raises(ServerUnavailable):
        box.deliver(odd)  # type: ignore[arg-type]
    assert box.pending() and not odd.completed
    assert box.deliver(odd) == 1 and odd.completed == {4} and not box.pending()  # type: ignore[arg-type]


def test_a_result_rides_on_the_next_lease_and_stays_until_acknowledged(tmp_path: Path) -> None:
    box = Outbox(tmp_path / "box")
    box.put_point(Point(1, "w", 100, {"fitness": 0.5}))
    first = box.put(Result(1, "w", metrics={"fitness": 1.0}), b"policy")

    def lease(client: FakeClient) -> Callable[[Any], Any]:
        return lambda done: client.work("w", ["autorl-worker"], finished=done)

    away = FakeClient(down=99)
    with pytest.raises(ServerUnavailable):  # the server is away: nothing leaves the disk
        box.deliver_then_lease(away, first, lease(away))  # type: ignore[arg-type]
    assert first.exists() and first.with_suffix(".artifact").exists() and box.pending_points()
    back = FakeClient()
    assert box.deliver_then_lease(back, first, lease(back)) == "next trial"  # type: ignore[arg-type]
    # The curve, then the policy, then the completion and the next lease in one request.
    assert back.calls == [("measurement 100", 1), ("upload", 1), ("work+complete", 1)]
    assert sorted(p.name for p in box.dir.iterdir()) == [".autorl-outbox", ".lock"]

    # The policy refused (the trial finished, or went to another attempt): the completion alone,
    # which says why (never a policy after it), then a plain lease.
    late = FakeClient()
    late.refuses_artifact = True
    second = box.put(Result(2, "w", metrics={"fitness": 2.0}), b"policy")
    assert box.deliver_then_lease(late, second, lease(late)) == "next trial"  # type: ignore[arg-type]
    assert late.calls == [("complete", 2), ("work", 0)]

    # Refused as malformed: kept aside, and the next trial asked for without it.
    third = box.put(Result(3, "w", metrics={"nope": 1.0}), None)
    rejecting = FakeClient()
    rejecting.invalid = True
    assert box.deliver_then_lease(rejecting, third, lease(rejecting)) == "next trial"  # type: ignore[arg-type]
    assert rejecting.calls == [("work", 0)] and (box.dir / "trial-3-w.rejected").exists()

    # Another worker has it (a 409): dropped, and the next trial asked for.
    fourth = box.put(Result(4, "w", infeasible_reason="diverged: NaN"), None)
    taken = FakeClient()
    taken.conflict_on_complete = True
    assert box.deliver_then_lease(taken, fourth, lease(taken)) == "next trial"  # type: ignore[arg-type]
    assert taken.calls == [("work", 0)] and not box.pending()

    # A 200 that does not fit: taken (the file goes) if it is a JSON object, kept if not.
    fifth = box.put(Result(5, "w", metrics={"fitness": 1.0}), None)
    odd = FakeClient()
    odd.odd_answer = ["html", {"trial": {"id": 9}}]
    with pytest.raises(ServerUnavailable):
        box.deliver_then_lease(odd, fifth, lease(odd))  # type: ignore[arg-type]
    assert fifth.exists()
    with pytest.raises(UnexpectedResponse):
        box.deliver_then_lease(odd, fifth, lease(odd))  # type: ignore[arg-type]
    assert not fifth.exists() and odd.completed == {5}


def _trial() -> Trial:
    expires = datetime.now(timezone.utc) + timedelta(seconds=2)  # heartbeats every 0.5 s
    return Trial(
        id=7, study_id=1, number=0, state="active", parameters={}, lease_expires_at=expires
    )


def test_the_follower_keeps_the_learning_curve_while_the_server_is_away(tmp_path: Path) -> None:
    client = FakeClient(down=3)
    box = Outbox(tmp_path / "box")
    follower = _Follower(client, _trial(), "w", threading.Event(), box)  # type: ignore[arg-type]
    follower.start()
    follower.on_evaluation(100, {"fitness": 1.0})
    wait_for(lambda: ("measurement 100", 7) in client.calls, timeout=10, what="the retry")
    follower.on_evaluation(200, {"fitness": 2.0})
    follower.done.set()  # training ended: what is pending is posted before the thread ends
    follower.join(timeout=10)
    assert not follower.is_alive()
    assert [c for c, _ in client.calls if c.startswith("measurement")] == [
        "measurement 100",
        "measurement 200",
    ]
    assert follower.on_step(300) and not follower.lost.is_set()
    assert not box.pending_points()  # posted, so no longer kept


def test_curve_points_the_server_missed_go_before_the_result(tmp_path: Path) -> None:
    box = Outbox(tmp_path / "box")
    follower = _Follower(FakeClient(down=99), _trial(), "w", threading.Event(), box)  # type: ignore[arg-type]
    follower.start()
    for step in (100, 200, 300):
        follower.on_evaluation(step, {"fitness": step / 100})
    follower.done.set()  # training ended while the server is away
    follower.join(timeout=10)
    assert not follower.is_alive() and len(box.pending_points()) == 3
    box.put(Result(7, "w", metrics={"fitness": 3.0}), None)
    box.put_point(Point(8, "w", 5, {"fitness": 0.0}))  # of a trial without a result yet
    back = FakeClient()
    assert box.deliver(back) == 1  # type: ignore[arg-type]
    assert back.calls == [
        ("measurement 100", 7),
        ("measurement 200", 7),
        ("measurement 300", 7),
        ("complete", 7),
    ]
    assert [p.name for p in box.pending_points()] == ["curve-8-w-000000000000005.json"]
    box.drop_points(8)
    assert not box.pending_points()


def test_an_outbox_belongs_to_one_process_and_orphans_are_adopted(tmp_path: Path) -> None:
    root = tmp_path / "outbox"
    mine = Outbox(root / "mine")
    alive = Outbox(root / "alive")
    alive.put(Result(1, "alive", metrics={"fitness": 1.0}), None)
    with pytest.raises(OutboxInUse, match="in use by pid"):
        Outbox(root / "alive")
    dead = Outbox(root / "dead")
    dead.put(Result(2, "dead", metrics={"fitness": 2.0}), b"policy")
    dead.put_point(Point(2, "dead", 10, {"fitness": 1.0}))
    dead.put_point(Point(3, "dead", 10, {"fitness": 1.0}))  # its trial never finished
    dead.close()  # what a killed process leaves: files, and a lock nobody holds
    client = FakeClient()
    adopt_orphans(root, mine.dir, lambda box: box.deliver(client))  # type: ignore[arg-type]
    assert client.calls == [("measurement 10", 2), ("upload", 2), ("complete", 2)]
    assert not (root / "dead").exists() and alive.pending()  # the live one is left alone
    mine.close()
    alive.close()


def test_the_follower_relays_stop_lost_and_shutdown(tmp_path: Path) -> None:
    shutdown = threading.Event()
    box = Outbox(tmp_path / "box")
    client = FakeClient(stop=True)
    stopping = _Follower(client, _trial(), "w", shutdown, box)  # type: ignore[arg-type]
    stopping.start()
    wait_for(stopping.should_stop.is_set, timeout=5, what="should_stop")
    assert stopping.on_step(10) is False
    shutdown.set()
    # The follower gives the trial back at once, whatever the training thread is doing.
    stopping.join(timeout=5)
    assert not stopping.is_alive() and stopping.given_back
    assert client.calls[-1] == ("release", 7)
    with pytest.raises(Interrupted, match="shutdown"):
        stopping.on_step(11)

    lost = _Follower(FakeClient(taken=True), _trial(), "w", threading.Event(), box)  # type: ignore[arg-type]
    lost.start()
    wait_for(lost.lost.is_set, timeout=5, what="the lost lease")
    with pytest.raises(Interrupted, match="lease lost"):
        lost.on_step(10)
    lost.join(timeout=5)
    assert not lost.is_alive()


def test_a_shutdown_interrupts_the_final_evaluation() -> None:
    """Between evaluation episodes train() asks the hooks again, so a worker told to stop does
    not first sit through eval_episodes x 1000 steps."""

    class Leaving:
        after_training = 0

        def on_step(self, num_timesteps: int) -> bool:
            if num_timesteps >= 256:  # the last training step, then before each episode
                self.after_training += 1
                if self.after_training == 3:
                    raise Interrupted("shutdown")
            return True

        def on_evaluation(self, num_timesteps: int, metrics: dict[str, float]) -> None:
            pass

    config = {
        "task": "Hopper-v5",
        "algorithm": "ppo",
        "search": "none",
        "objective": "task",
        "train_steps": 256,
        "eval_episodes": 100_000,
        "hyperparameters": {"n_steps": 16, "batch_size": 64},
    }
    hooks = Leaving()
    with pytest.raises(Interrupted):
        train(config, {}, seed=0, hooks=hooks, device="cpu")
    assert hooks.after_training == 3  # one episode, then out


def test_a_cuda_worker_without_a_gpu_refuses_to_start(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    out = subprocess.run(
        [
            *(sys.executable, "-m", "autorl.worker.cli", "--server", "http://127.0.0.1:9"),
            *("--device", "cuda", "--outbox", str(tmp_path)),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "no CUDA GPU" in out.stderr


def test_a_worker_reads_its_token_from_a_file_or_refuses_to_start(tmp_path: Path) -> None:
    """--token-file (AUTORL_TOKEN_FILE): the token on no command line and in no environment."""
    token = "s3cret-token-from-a-file-0123456789"
    (tmp_path / "token").write_text(token + "\n")
    worker = [sys.executable, "-m", "autorl.worker.cli", "--outbox", str(tmp_path / "box")]
    with server_process(f"sqlite:///{tmp_path / 'db'}", token=token) as url:
        env = {**os.environ, "AUTORL_TOKEN": "", "AUTORL_TOKEN_FILE": str(tmp_path / "token")}
        ok = subprocess.run(
            [*worker, "--server", url, "--max-trials", "1", "--exit-when-idle"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )
        assert ok.returncode == 0, ok.stderr  # a wrong token would exit 2 (refused)
        assert "no work left" in ok.stderr
    env["AUTORL_TOKEN_FILE"] = str(tmp_path / "missing")
    out = subprocess.run(
        [*worker, "--server", "http://127.0.0.1:9"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert out.returncode == 2 and "cannot read the token file" in out.stderr


def test_first_heartbeat_comes_at_a_random_point_of_the_interval() -> None:
    """Workers started together must not beat together for their trials' whole length: the
    first beat is spread over the interval, and never later than it (the lease margin)."""
    draws = [first_beat(30.0) for _ in range(400)]
    assert all(0.0 < d <= 30.0 for d in draws)
    assert min(draws) < 5.0 and max(draws) > 25.0  # spread over the interval, not at its end
