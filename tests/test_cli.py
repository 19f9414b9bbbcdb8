"""The `autorl` command against a real server: db upgrade, study create/list/show/stop, status."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from alembic.script import ScriptDirectory

from autorl.server.db import Database, alembic_config
from helpers import ROOT, server_process


def autorl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_db_upgrade_and_current(tmp_path: Path) -> None:
    db = str(tmp_path / "cli.db")
    head = ScriptDirectory.from_config(alembic_config(Database(db))).get_current_head()
    assert head is not None and head != "0001"
    up = autorl("db", "upgrade", "--db", db)
    assert up.returncode == 0 and f"database revision: {head} (code head: {head})" in up.stdout
    assert head in autorl("db", "current", "--db", db).stdout


def test_study_commands(sqlite_url: str) -> None:
    with server_process(sqlite_url) as url:
        made = autorl(
            "study",
            "create",
            "--server",
            url,
            "--task",
            "Walker2d-v5",
            "--algorithm",
            "sac",
            "--search",
            "hyperparameters",
            "--trials",
            "5",
            "--parallel",
            "2",
            "--json",
        )
        assert made.returncode == 0, made.stderr
        study = json.loads(made.stdout)
        assert study["executor"] == "autorl-worker" and study["counts"] == {"queued": 1}
        assert {p["name"] for p in study["parameters"]} >= {"learning_rate", "gamma", "tau"}
        listed = autorl("study", "list", "--server", url, "--json")
        assert [s["name"] for s in json.loads(listed.stdout)["studies"]] == [study["name"]]
        shown = json.loads(autorl("study", "show", study["name"], "--server", url, "--json").stdout)
        assert shown["trials"][0]["is_seed"] and shown["trials"][0]["state"] == "queued"
        stopped = autorl("study", "stop", str(study["id"]), "--server", url)
        assert "is stopped" in stopped.stdout
        status = json.loads(autorl("status", "--server", url, "--json").stdout)
        assert status["studies"][0]["state"] == "stopped"
        # Its queued seed trial was stopped with it: finished, so it counts as done.
        assert status["studies"][0]["counts"] == {"stopped": 1}
        assert "1/5" in autorl("status", "--server", url).stdout
        missing = autorl("study", "show", "nope", "--server", url)
        assert missing.returncode == 1 and "no study named 'nope'" in missing.stderr
        bad = autorl("study", "create", "--server", url, "--task", "Nope-v1")
        assert bad.returncode == 2 and "unknown task 'Nope-v1'" in bad.stderr
        assert "Traceback" not in bad.stderr
