"""Faults across a real network, not loopback: the server, PostgreSQL and two `autorl-worker`
processes each in a network namespace of their own, joined by links that delay every packet by
50 ± 20 ms and lose 5% of them (tests/netem_star.py: netem's faults in user space, as this
kernel has no sch_netem), and one worker cut off for 30 s in the middle of a trial.

What it shows: every result the server acknowledged is kept and none is doubled; the cut-off
worker's lease expires and the other worker takes the trial over; the cut-off worker's late
result (it finished training while cut off) waits in its outbox and, once the link is back, is
answered 409 and dropped; and the lease and heartbeat settings (a 15 s lease, heartbeats every
quarter of it) do not flap under the delay and loss: the only lease that expires is the cut-off
one. Needs root (network namespaces, TUN devices); skipped with the reason elsewhere.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pytest

from autorl.client import Client
from autorl.rl.studies import build_study_spec
from autorl.server.process import server_command, server_env, spawn, stop_process, wait_http
from helpers import ROOT, PostgresCluster

pytestmark = pytest.mark.slow

ADDRESSES = {
    "server": "198.18.0.1",  # 198.18.0.0/15: set aside for testing networks (RFC 2544)
    "postgres": "198.18.0.2",
    "w1": "198.18.0.3",
    "w2": "198.18.0.4",
    "observer": "198.18.0.254",  # this test itself, in its own namespace, without faults
}
LEASE_S = 15.0
PARTITION_S = 30.0
PORT = 8765


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces and TUN devices need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    if not Path("/dev/net/tun").exists():
        return "no /dev/net/tun"
    return None


@dataclass
class Network:
    namespaces: dict[str, str]  # role -> namespace
    star: subprocess.Popen[str]

    def tell(self, line: str) -> None:
        assert self.star.stdin is not None
        self.star.stdin.write(line + "\n")
        self.star.stdin.flush()

    def stats(self) -> dict[str, int]:
        self.tell("stats")
        assert self.star.stdout is not None
        return dict(json.loads(self.star.stdout.readline()))

    def run_in(self, role: str, cmd: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespaces[role], *cmd]


@pytest.fixture
def network(tmp_path: Path) -> Iterator[Network]:
    why = _why_not()
    if why is not None:
        pytest.skip(why)
    tag = f"ar{os.getpid()}"
    namespaces = {role: f"{tag}-{role}" for role in ADDRESSES if role != "observer"}
    for ns in namespaces.values():
        subprocess.run(["ip", "netns", "add", ns], check=True)
    config = {
        "nodes": [
            {"name": role, "netns": namespaces.get(role), "address": address}
            for role, address in ADDRESSES.items()
        ],
        "delay_ms": 50,
        "jitter_ms": 20,
        "loss": 0.05,
        "seed": 20,
        "clean": ["observer"],
    }
    (tmp_path / "star.json").write_text(json.dumps(config))
    star = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "netem_star.py"), str(tmp_path / "star.json")],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert star.stdout is not None and star.stdout.readline().strip() == "ready"
        yield Network(namespaces, star)
    finally:
        if star.poll() is None:
            star.communicate("quit\n", timeout=10)
        for ns in namespaces.values():
            subprocess.run(["ip", "netns", "del", ns], check=False)


def wait_for(what: str, predicate: Callable[[], Any], timeout: float) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except Exception:  # the network is lossy: a look that fails is looked again
            value = None
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")


def start_worker(
    net: Network, name: str, url: str, tmp: Path
) -> tuple[subprocess.Popen[bytes], Path]:
    log = tmp / f"{name}.log"
    cmd = [
        *(sys.executable, "-m", "autorl.worker.cli", "--server", url, "--worker-id", name),
        *("--outbox", str(tmp / f"outbox-{name}"), "--poll-max", "1", "--device", "cpu"),
    ]
    out: IO[bytes] = log.open("wb")
    env = {**os.environ, "MUJOCO_GL": "egl", "XDG_STATE_HOME": str(tmp / "state")}
    proc = spawn(net.run_in(name, cmd), out=out, env=env)
    out.close()
    return proc, log


def delivered(log: Path) -> list[int]:
    return [int(t) for t in re.findall(r"delivered the result of trial (\d+)", log.read_text())]


def test_a_partitioned_worker_is_taken_over_and_nothing_is_lost_or_doubled(
    network: Network, tmp_path: Path
) -> None:
    try:
        pg = PostgresCluster(host=ADDRESSES["postgres"], netns=network.namespaces["postgres"])
        pg.start()
    except (FileNotFoundError, OSError) as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"PostgreSQL is not available here: {exc}")
    procs: list[subprocess.Popen[bytes]] = []
    try:
        db = pg.new_database()
        cmd = server_command(
            db, port=PORT, lease_seconds=LEASE_S, host=ADDRESSES["server"], extra=["--insecure"]
        )
        server_log = (tmp_path / "server.log").open("wb")
        procs.append(spawn(network.run_in("server", cmd), out=server_log, env=server_env(None)))
        url = f"http://{ADDRESSES['server']}:{PORT}"
        wait_http(url + "/healthz", timeout=180, proc=procs[0])
        _run(network, procs, url, tmp_path)
    finally:
        for proc in reversed(procs):
            stop_process(proc)
        pg.stop()


def _run(net: Network, procs: list[subprocess.Popen[bytes]], url: str, tmp: Path) -> None:
    spec, seeds = build_study_spec(
        task="Hopper-v5",
        algorithm="ppo",
        search="reward",
        objective="task",
        train_steps=1000,
        eval_episodes=2,
        eval_interval=250,
        trials=2,
        parallel=1,  # one trial at a time: the other worker waits, free to take it over
        seed=0,
        hyperparameters={"n_steps": 16, "batch_size": 64},
    )
    with Client(url, retries=10) as c:
        study = c.create_study(spec)
        for body in seeds:
            c.add_trial(study.id, body["parameters"])
        w1, log1 = start_worker(net, "w1", url, tmp)
        procs.append(w1)
        first = wait_for(
            "w1 training its first trial",
            lambda: next(
                (
                    t
                    for t in c.all_trials(study.id)
                    if t.worker_id == "w1" and c.get_trial(t.id).measurements
                ),
                None,
            ),
            240,
        )
        w2, log2 = start_worker(net, "w2", url, tmp)
        procs.append(w2)
        cut = time.monotonic()
        net.tell("down w1")
        taken = wait_for(
            "w2 to take the trial over",
            lambda: (t := c.get_trial(first.id)).worker_id == "w2" and t.attempt == 2 and t,
            LEASE_S + 90,
        )
        takeover_s = time.monotonic() - cut
        time.sleep(max(0.0, PARTITION_S - (time.monotonic() - cut)))
        net.tell("up w1")
        back = time.monotonic()
        wait_for(
            "the study to finish",
            lambda: c.get_study(study.id).state == "completed",
            300,
        )
        wait_for("w1's outbox to empty", lambda: not list((tmp / "outbox-w1").rglob("trial-*")), 60)
        trials = c.all_trials(study.id)
        full = {t.id: c.get_trial(t.id) for t in trials}
        metrics = _metrics(url)
    stats = net.stats()
    text1 = log1.read_text()

    # The trial w1 was cut off in went to w2 when w1's lease expired, and only then.
    assert taken.state == "active" and LEASE_S - 1 <= takeover_s <= LEASE_S + 90
    # w1 finished it while cut off: its result waited on disk and, the link back, was refused.
    assert f"trial {first.id} done" in text1
    refused = re.search(rf"the server refused the result of trial {first.id}: .*409", text1)
    assert refused, text1[-3000:]
    assert metrics["409"] >= 1
    # Every acknowledged result is kept, once: each trial completed by the one worker that was
    # told so, and no learning-curve step twice.
    acked = {"w1": delivered(log1), "w2": delivered(log2)}
    assert sorted(acked["w1"] + acked["w2"]) == sorted(full)  # nothing lost, nothing doubled
    for worker, ids in acked.items():
        for tid in ids:
            assert full[tid].state == "completed" and full[tid].worker_id == worker
    for t in full.values():
        steps = [m.step for m in t.measurements]
        assert len(steps) == len(set(steps))
    assert full[first.id].worker_id == "w2" and full[first.id].attempt == 2
    # No flapping: the only lease that expired is the cut-off one.
    assert metrics["expired"] == 1
    assert "abandoning" not in log2.read_text()
    assert stats["lost"] > 0 and stats["partitioned"] > 0  # the faults were there
    print(
        f"\nnetwork: takeover {takeover_s:.1f}s after the cut (lease {LEASE_S:.0f}s), link back "
        f"after {back - cut:.0f}s; acknowledged {acked}, lost 0, doubled 0; leases expired "
        f"{metrics['expired']:.0f}; 409s {metrics['409']:.0f}; packets {stats}"
    )


def _metrics(url: str) -> dict[str, float]:
    import httpx
    from prometheus_client.parser import text_string_to_metric_families

    text = httpx.get(url + "/metrics", timeout=30).text
    out = {"expired": 0.0, "409": 0.0}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            if family.name == "autorl_leases_expired" and s.name.endswith("_total"):
                out["expired"] += s.value
            elif s.name == "autorl_http_requests_total" and s.labels.get("status") == "409":
                out["409"] += s.value
    return out
