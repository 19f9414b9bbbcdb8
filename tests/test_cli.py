"""The `autorl` command against a real server: db upgrade, study create/list/show/stop, status."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from alembic.script import ScriptDirectory

from autorl.client import Client
from autorl.client import formatting as fmt
from autorl.server.db import Database, alembic_config
from helpers import ROOT, server_process


def autorl(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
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


def test_names_print_as_text_never_as_markup_or_control_codes(sqlite_url: str) -> None:
    """Issue 18 item 5: names and values from the server are shown as they are. Rich markup in a
    name crashed `study list` and `status` for everyone (`[/]`), swallowed part of a name
    (`walker [v1]` and `walker [v2]` both read `walker`) or made it a hyperlink (OSC 8); an ESC
    in a config value reached the terminal."""
    link = "[link=https://evil.test]click me[/link]"
    esc = "\x1b]8;;https://evil.test\x1b\\x\x1b]8;;\x1b\\ \x1b[31mred"
    names = ["[/]", "walker [v1]", "walker [v2]", link, ":warning: [bold]"]
    with server_process(sqlite_url) as url, Client(url) as c:
        for name in names:
            c.create_study(
                {
                    "name": name,
                    "algorithm": "random",
                    "parameters": [{"name": "[/x]", "type": "float", "min": 0, "max": 1}],
                    "config": {"note": "[/]", "esc": esc},
                }
            )
        study = c.lookup_study("[/]")
        c.add_trial(study.id, {"[/x]": 0.5})
        env = {**os.environ, "COLUMNS": "300"}  # no table cell wrapped at 80 columns
        outputs = {
            "list": autorl("study", "list", "--server", url, env=env),
            "status": autorl("status", "--server", url, env=env),
            "show": autorl("study", "show", "[/]", "--server", url, env=env),
            "stop": autorl("study", "stop", link, "--server", url, env=env),
            "missing": autorl("study", "show", "[/nope]", "--server", url, env=env),
        }
    for what, out in outputs.items():
        shown = out.stdout + out.stderr
        assert "Traceback" not in shown and "\x1b" not in shown, (what, shown)
    for what in ("list", "status"):
        assert outputs[what].returncode == 0, outputs[what].stderr
        for name in names:
            assert name in outputs[what].stdout, (what, name)
    show = outputs["show"]
    assert show.returncode == 0 and show.stdout.startswith("[/] (id ")
    assert "[/x]=0.5" in show.stdout and '"note": "[/]"' in show.stdout
    # json.dumps already writes ESC as \u001b; the CLI never writes the raw byte.
    assert "\\u001b]8;;https://evil.test" in show.stdout
    assert "is stopped" in outputs["stop"].stdout
    assert outputs["missing"].returncode == 1 and "[/nope]" in outputs["missing"].stderr


def test_text_escapes_what_is_not_printable() -> None:
    assert fmt.text("walker [v1]") == "walker [v1]"
    assert fmt.text("a\x1b[31mb\nc\u202ed\x9b") == "a\\x1b[31mb\\x0ac\\u202ed\\x9b"
    assert fmt.text("café 中 🙂") == "café 中 🙂"
