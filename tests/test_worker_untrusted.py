"""What a server says is untrusted input: a worker and the CLI next to studies they cannot read
(stored straight into the database, as an older server or a hand edit leaves them, since the API
refuses such input) skip them with a clear line and go on with the rest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa
from test_worker import create, start_worker

from autorl.client import Client, UnexpectedResponse
from helpers import ROOT

pytestmark = pytest.mark.slow

GOOD_CONFIG = {"task": "Hopper-v5", "algorithm": "ppo", "search": "none", "train_steps": 256}


def _store_json(db_url: str, table: str, column: str, row_id: int, text: str) -> None:
    """Put JSON text into a row as it is, past every check of the API."""
    engine = sa.create_engine(db_url)
    value = "CAST(:v AS JSON)" if engine.dialect.name == "postgresql" else ":v"
    try:
        with engine.begin() as conn:
            done = conn.execute(
                sa.text(f"UPDATE {table} SET {column} = {value} WHERE id = :id"),
                {"v": text, "id": row_id},
            )
            assert done.rowcount == 1
    finally:
        engine.dispose()


def _unreadable_studies(c: Client, db_url: str) -> dict[str, int]:
    """Three studies no client can fully read, and whose trials no worker can run."""
    nan = c.create_study(
        {
            "name": "nan-values",
            "algorithm": "random",
            "max_trials": 1,
            "executor": "autorl-worker",
            "parameters": [{"name": "x", "type": "categorical", "values": [1, 2]}],
            "config": GOOD_CONFIG,
        }
    )
    c.add_trial(nan.id, {"x": 1})
    # 1e400 reads back as infinity, which the server serves as null: the study no longer fits
    # the wire format (as a NaN stored before the API refused them).
    spec = '[{"name": "x", "type": "categorical", "values": [1, 1e400], "scale": "linear"}]'
    _store_json(db_url, "studies", "parameters", nan.id, spec)

    huge = c.create_study(
        {
            "name": "huge-int",
            "algorithm": "random",
            "max_trials": 1,
            "executor": "autorl-worker",
            "config": GOOD_CONFIG,
        }
    )
    # A 400-digit learning rate: readable JSON, but a float check overflows on it.
    config = json.dumps({**GOOD_CONFIG, "hyperparameters": {"learning_rate": 10**400}})
    _store_json(db_url, "studies", "config", huge.id, config)

    odd = c.create_study(
        {
            "name": "nan-metric",
            "algorithm": "random",
            "max_trials": 5,
            "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
        }
    )
    (t,) = c.suggest(odd.id, "by-hand")
    c.complete(t.id, "by-hand", {"fitness": 1.0})
    _store_json(db_url, "trials", "metrics", t.id, '{"fitness": 1e400}')
    return {"nan-values": nan.id, "huge-int": huge.id, "nan-metric": odd.id}


def autorl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_a_worker_skips_what_it_cannot_read_and_serves_the_rest(
    db_url: str, server: str, tmp_path: Path
) -> None:
    url = server
    with Client(url) as c:
        odd = _unreadable_studies(c, db_url)
        with pytest.raises(UnexpectedResponse) as caught:  # not a pydantic error
            c.get_study(odd["nan-values"])
        assert caught.value.payload["name"] == "nan-values"  # type: ignore[index]
        assert caught.value.reason.startswith("parameters.0.values.1: fits none of the types")
        good = create(url, search="none", trials=1, parallel=1, eval_interval=128, name="good")
        w = start_worker(url, tmp_path, "sceptic", "--exit-when-idle")
        assert w.wait(timeout=300) == 0
        log = (tmp_path / "sceptic.log").read_text()
        assert "Traceback" not in log

        (t_good,) = c.all_trials(good)
        assert t_good.state == "completed" and t_good.worker_id == "sceptic"
        assert c.get_trial(t_good.id).measurements
        for name, needle in (("nan-values", "cannot read"), ("huge-int", "invalid config")):
            (trial,) = c.all_trials(odd[name])
            assert trial.state == "infeasible" and needle in (trial.infeasible_reason or "")
            assert f"trial {trial.id}" in log

        # The CLI shows every study, the odd ones as far as they go, and says which are odd.
        listed = autorl("study", "list", "--server", url)
        assert listed.returncode == 0, listed.stderr
        for name in ("good", "nan-values", "huge-int", "nan-metric"):
            assert name in listed.stdout
        assert "nan-values" in listed.stderr and "nan-metric" in listed.stderr
        as_json = json.loads(autorl("study", "list", "--server", url, "--json").stdout)
        assert len(as_json["studies"]) == 4
        for ref in ("nan-values", str(odd["nan-values"]), "nan-metric", "good"):
            shown = autorl("study", "show", ref, "--server", url)
            assert shown.returncode == 0 and "Traceback" not in shown.stderr, shown.stderr
        shown = autorl("study", "show", "nan-metric", "--server", url)
        assert "(unreadable)" in shown.stdout and "fitness" in shown.stderr
        status = autorl("status", "--server", url)
        assert status.returncode == 0 and "nan-values" in status.stdout, status.stderr
        stopped = autorl("study", "stop", "nan-metric", "--server", url)
        assert stopped.returncode == 0 and "is stopped" in stopped.stdout, stopped.stderr
