"""`autorl run` end to end: a tiny experiment in a run folder (embedded server, real workers,
real PPO training), interrupted with Ctrl-C and resumed, its report checked against the
database; the same against a separately started server; and the experiment file format."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sqlite3
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from autorl.cli import experiment_cmds
from autorl.cli.main import main
from autorl.client import Client
from autorl.client.models import StudySpec
from autorl.experiments.experiment import (
    BASE_ARMS,
    QUICK,
    Experiment,
    ExperimentError,
    arm_of_study_name,
    load_experiment,
)
from autorl.experiments.processes import LocalServer
from autorl.experiments.report import percent
from autorl.experiments.runner import prepare_run_dir
from helpers import ROOT, server_process, stop_process

EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))

# A few hundred PPO steps per trial (2 iterations of 8 envs x 16 steps), 2 evaluation episodes:
# each trial trains and is scored in a couple of seconds.
TINY = """
name = "{name}"
task = "Walker2d-v5"
algorithm = "ppo"
objective = "task"
seed = 3

[budget]
train_steps = 256
eval_episodes = 2
eval_interval = 128

[search]
trials = {trials}
parallel = 2
ht_seeds = {ht_seeds}
retrain_seeds = {retrain_seeds}

[hyperparameters]
n_steps = 16
batch_size = 64
"""


def write_tiny(
    path: Path, name: str, *, trials: int = 3, ht_seeds: int = 2, retrain_seeds: int = 0
) -> Path:
    text = TINY.format(name=name, trials=trials, ht_seeds=ht_seeds, retrain_seeds=retrain_seeds)
    path.write_text(text)
    return path


def autorl(*args: str) -> list[str]:
    return [sys.executable, "-m", "autorl.cli.main", *args]


def _env(tmp: Path) -> dict[str, str]:
    # Workers' default outbox and state under the test's folder, never the user's.
    return {**os.environ, "XDG_STATE_HOME": str(tmp / "state"), "AUTORL_TOKEN": ""}


def db_rows(db: Path, sql: str, *params: Any) -> list[tuple[Any, ...]]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30) as conn:
        return list(conn.execute(sql, params))


def trials_by_study(db: Path) -> dict[str, list[dict[str, Any]]]:
    rows = db_rows(
        db,
        "SELECT s.name, t.id, t.number, t.state, t.value, t.metrics, t.attempt, t.completed_at, "
        "t.reused_from FROM trials t JOIN studies s ON s.id = t.study_id "
        "ORDER BY s.name, t.number",
    )
    out: dict[str, list[dict[str, Any]]] = {}
    for name, tid, number, state, value, metrics, attempt, completed_at, reused in rows:
        out.setdefault(name, []).append(
            {
                "id": tid,
                "number": number,
                "state": state,
                "value": value,
                "metrics": json.loads(metrics) if metrics else None,
                "attempt": attempt,
                "completed_at": completed_at,
                "reused_from": reused,
            }
        )
    return out


def check_report_against_db(
    report: dict[str, Any], db: Path, name: str, top: int, arms: tuple[str, ...] = BASE_ARMS
) -> None:
    trials = trials_by_study(db)
    best: dict[str, float] = {}
    assert tuple(report["arms"]) == arms
    for arm in arms:
        rows = trials[f"{name}-{arm}"]
        values = sorted((r["value"] for r in rows if r["state"] == "completed"), reverse=True)
        s = report["arms"][arm]
        assert s["completed"] == len(values) == len(rows)
        assert s["best_fitness"] == pytest.approx(values[0])
        assert s["top_mean"] == pytest.approx(statistics.fmean(values[:top]))
        spread = statistics.stdev(values[:top]) if len(values[:top]) > 1 else 0.0
        assert s["top_std"] == pytest.approx(spread)
        best_row = next(r for r in rows if r["id"] == s["best"]["trial_id"])
        assert best_row["value"] == pytest.approx(values[0])
        cross = report["cross_evaluation"][arm]
        for key in ("task_objective_mean", "standard_return_mean", "episode_length_mean"):
            assert cross[key] == pytest.approx(best_row["metrics"][key])
        best[arm] = values[0]
    imp = report["improvement_percent"]
    assert imp["autorl_over_ht"] == pytest.approx(
        (best["autorl"] - best["ht"]) / abs(best["ht"]) * 100
    )
    assert imp["autorl_over_hp"] == pytest.approx(
        (best["autorl"] - best["hp"]) / abs(best["hp"]) * 100
    )
    assert imp["hp_over_ht"] == pytest.approx((best["hp"] - best["ht"]) / abs(best["ht"]) * 100)


def check_retrain_against_db(report: dict[str, Any], db: Path, name: str, seeds: int) -> None:
    """Each arm's best configuration re-trained on the same fresh seeds, reported paired."""
    trials = trials_by_study(db)
    params = {i: json.loads(p) for i, p in db_rows(db, "SELECT id, parameters FROM trials")}
    study_seeds = dict(db_rows(db, "SELECT name, seed FROM studies"))
    retrain = report["retrain"]
    assert retrain["seeds"] == seeds
    by_seed = {}
    for arm in BASE_ARMS:
        rows = trials[f"{name}-{arm}-retrain"]
        assert [r["state"] for r in rows] == ["completed"] * seeds
        best_id = report["arms"][arm]["best"]["trial_id"]
        # The best configuration, on seeds that no search trial had: another study seed.
        assert all(params[r["id"]] == params[best_id] for r in rows)
        assert study_seeds[f"{name}-{arm}-retrain"] != study_seeds[f"{name}-{arm}"]
        by_seed[arm] = [r["value"] for r in rows]
        assert retrain["arms"][arm]["values"] == pytest.approx(by_seed[arm])
        assert retrain["arms"][arm]["mean"] == pytest.approx(statistics.fmean(by_seed[arm]))
    # All arms' retrain studies share one study seed: trial n trains with the same seed.
    assert len({study_seeds[f"{name}-{arm}-retrain"] for arm in BASE_ARMS}) == 1
    diff = retrain["differences"]["autorl_minus_ht"]
    assert diff["diff"] == pytest.approx(
        statistics.fmean(by_seed["autorl"]) - statistics.fmean(by_seed["ht"])
    )
    assert diff["seeds"] == seeds == diff["wins"] + diff["losses"] + diff["ties"]


def check_plots(folder: Path) -> None:
    for png in (
        "learning_curves",
        "optimization_history",
        "sorted_trials",
        "best_vs_steps",
        "reward_weights",
        "hyperparameters",
    ):
        data = (folder / f"{png}.png").read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000, png


# --- end to end -------------------------------------------------------------------------------


def _completed_now(db: Path) -> int:
    """Completed trials; 0 while the database is not there yet or SQLite is busy. A short
    timeout: a read-only reader of a WAL database waiting on its busy handler (up to 30 s in
    db_rows) could look while the run goes past the moment it was waiting for."""
    sql = "SELECT count(*) FROM trials WHERE state = 'completed'"
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.2) as conn:
            return int(conn.execute(sql).fetchone()[0])
    except sqlite3.OperationalError:
        return 0


@contextlib.contextmanager
def _ctrl_c_reaches_children() -> Iterator[None]:
    """Python's own Ctrl-C handler in this process while children start. A child inherits an
    ignored SIGINT (bash ignores it for `cmd &` without job control, so a suite started in the
    background has it), and a Python started with SIGINT ignored never raises KeyboardInterrupt:
    the run would finish as if no Ctrl-C came. A handler (unlike an ignore) is reset to the
    default on exec, so the child starts as it would at a terminal."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _interrupted_early(
    cmd: list[str], cwd: Path, env: dict[str, str], search_trials: int
) -> tuple[subprocess.Popen[bytes], bytes, Path]:
    """Ctrl-C as soon as one trial has completed. The interrupt must land in the search; the
    tiny search lasts seconds, so on a machine busy enough to delay it past the search's end
    (the run then finishes, or stops in its re-training) the run is made once more, in a fresh
    folder: at most 3 times. A run that ignores Ctrl-C fails all 3. Returns the interrupted
    run's process, output and folder."""
    out = b""
    for attempt in range(3):
        run_dir = cwd / f"run{attempt}"
        db = run_dir / "autorl.db"
        with _ctrl_c_reaches_children():
            first = subprocess.Popen(
                [*cmd, "--out", str(run_dir)],
                cwd=cwd,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
            )
        try:
            deadline = time.monotonic() + 180
            while first.poll() is None and not _completed_now(db):
                assert time.monotonic() < deadline, "timed out waiting for a first completed trial"
                time.sleep(0.2)
            first.send_signal(signal.SIGINT)
            out, _ = first.communicate(timeout=90)
        finally:
            stop_process(first)
        done = db_rows(db, "SELECT count(*) FROM trials WHERE state = 'completed'")[0][0]
        if first.returncode == 130 and done < search_trials:
            return first, out, run_dir
    raise AssertionError(f"3 runs were not interrupted in their search: {out.decode()}")


@pytest.mark.slow
def test_run_is_interrupted_resumed_and_reported(tmp_path: Path) -> None:
    exp = write_tiny(tmp_path / "tiny.toml", "tiny", trials=3, ht_seeds=2, retrain_seeds=2)
    env = _env(tmp_path)

    # First run: Ctrl-C as soon as one trial has completed.
    base = autorl("run", str(exp), "--workers", "2", "--plain")
    first, out, run_dir = _interrupted_early(base, tmp_path, env, search_trials=2 + 3 + 3)
    db = run_dir / "autorl.db"
    cmd = [*base, "--out", str(run_dir)]
    assert first.returncode == 130, out.decode()
    assert b"run the same command to resume" in out
    before = trials_by_study(db)
    flat = [t for ts in before.values() for t in ts]
    done_before = {t["id"]: t for t in flat if t["state"] == "completed"}
    assert 1 <= len(done_before) < 2 + 3 + 3
    # Nothing is left leased to the stopped workers, and the server is gone.
    assert not [t for t in flat if t["state"] == "active"]
    assert not (run_dir / "server.json").exists()

    # Second run: the same command resumes and finishes.
    second = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, timeout=300)
    text = second.stdout.decode() + second.stderr.decode()
    assert second.returncode == 0, text
    assert "resuming tiny" in text
    after = trials_by_study(db)
    for arm, expected in (("ht", 2), ("hp", 3), ("autorl", 3)):
        rows = after[f"tiny-{arm}"]
        assert [r["number"] for r in rows] == list(range(expected))
        assert all(r["state"] == "completed" for r in rows)
    given_back = [t for t in flat if t["state"] == "queued" and t["attempt"] >= 1]
    for t in given_back:  # trained again from the start, once, or a copy of its twin's training
        now = next(r for rs in after.values() for r in rs if r["id"] == t["id"])
        again = t["attempt"] if now["reused_from"] is not None else t["attempt"] + 1
        assert (now["state"], now["attempt"]) == ("completed", again)
    for tid, t in done_before.items():  # completed before: kept as they were, not run again
        now = next(r for rs in after.values() for r in rs if r["id"] == tid)
        assert (now["value"], now["completed_at"], now["attempt"]) == (
            t["value"],
            t["completed_at"],
            t["attempt"],
        )
    states = db_rows(db, "SELECT name, state FROM studies ORDER BY name")
    assert states == [
        ("tiny-autorl", "completed"),
        ("tiny-autorl-retrain", "completed"),
        ("tiny-hp", "completed"),
        ("tiny-hp-retrain", "completed"),
        ("tiny-ht", "completed"),
        ("tiny-ht-retrain", "completed"),
    ]

    report = json.loads((run_dir / "report.json").read_text())
    check_report_against_db(report, db, "tiny", top=5)
    check_retrain_against_db(report, db, "tiny", seeds=2)
    check_plots(run_dir / "plots")
    assert "AutoRL" in text and "cross-evaluation" in text
    assert "headline" in text and "AutoRL - HT" in text

    # `autorl report RUN` reads the folder through a temporary server; same numbers.
    again = subprocess.run(
        autorl("report", str(run_dir), "--json", "--top", "2"),
        cwd=tmp_path,
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert again.returncode == 0, again.stderr.decode()
    check_report_against_db(json.loads(again.stdout), db, "tiny", top=2)

    # A third run has nothing left to do: no trial is added, the report is written again.
    third = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, timeout=120)
    assert third.returncode == 0, third.stderr.decode()
    assert trials_by_study(db) == after


@pytest.mark.slow
def test_run_against_a_separately_started_server(tmp_path: Path, sqlite_url: str) -> None:
    exp = write_tiny(tmp_path / "remote.toml", "remote", trials=2, ht_seeds=1)
    env = _env(tmp_path)
    with server_process(sqlite_url) as url:
        detach = subprocess.run(
            autorl("run", str(exp), "--server", url, "--detach", "--out", "out"),
            cwd=tmp_path,
            env=env,
            capture_output=True,
            timeout=60,
        )
        assert detach.returncode == 0, detach.stderr.decode()
        with Client(url) as c:
            studies = {s.name: s for s in c.list_studies().studies}
            assert sorted(studies) == ["remote-autorl", "remote-hp", "remote-ht"]
            assert studies["remote-hp"].counts == {"queued": 1}  # the hand-tuned seed trial
            assert studies["remote-ht"].max_trials == 1

        # A plain worker somewhere, and the runner waiting for it (no local workers).
        worker = subprocess.Popen(
            [sys.executable, "-m", "autorl.worker.cli", "--server", url, "--exit-when-idle"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            waited = subprocess.run(
                autorl("run", str(exp), "--server", url, "--out", "out", "--plain"),
                cwd=tmp_path,
                env=env,
                capture_output=True,
                timeout=300,
            )
            assert waited.returncode == 0, waited.stderr.decode()
            assert worker.wait(timeout=60) == 0
        finally:
            stop_process(worker)
        assert b"found study" in waited.stdout
        report = json.loads((tmp_path / "out" / "report.json").read_text())
        check_plots(tmp_path / "out" / "plots")

        rep = subprocess.run(
            autorl("report", "remote-hp", "--server", url, "--json"),
            cwd=tmp_path,
            env=env,
            capture_output=True,
            timeout=60,
        )
        assert rep.returncode == 0, rep.stderr.decode()
        assert json.loads(rep.stdout)["arms"] == report["arms"]  # a study names its experiment
        with Client(url) as c:
            for arm in BASE_ARMS:
                study = c.find_study(f"remote-{arm}")
                assert study is not None and study.state == "completed"
                values = [t.value for t in c.all_trials(study.id) if t.value is not None]
                assert report["arms"][arm]["best_fitness"] == pytest.approx(max(values))


# --- the experiment model ---------------------------------------------------------------------


def _docs_sample() -> Experiment:
    """The sample file of docs/experiments.md ("The experiment file")."""
    import re
    import tomllib

    from autorl.experiments.experiment import experiment_from_toml

    text = (ROOT / "docs" / "experiments.md").read_text().split("## The experiment file", 1)[1]
    block = re.search(r"```toml\n(.*?)```", text, re.S)
    assert block is not None
    return experiment_from_toml(tomllib.loads(block.group(1)), default_name="sample")


def test_one_source_for_the_defaults() -> None:
    """The model's defaults are the quick experiment, and the quick file, a flag-only run,
    `autorl run --help` and the docs' sample file all say the same."""
    assert Experiment(name=QUICK.name, description=QUICK.description) == QUICK
    assert load_experiment(ROOT / "examples" / "quick.toml") == QUICK
    assert experiment_cmds.experiment_from_args(_run_args()) == QUICK
    assert _docs_sample() == QUICK
    assert (QUICK.task, QUICK.train_steps, QUICK.total_trials, QUICK.retrain_seeds) == (
        "Hopper-v5",
        100_000,
        2 + 4 + 4,
        1,
    )
    parser = argparse.ArgumentParser()
    experiment_cmds.add_parsers(parser.add_subparsers(), lambda p: None)
    run = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in run.choices["run"]._actions}
    shown = [k for k in Experiment.model_fields if k in helps and "default" in helps[k]]
    assert len(shown) >= 14
    for key in shown:
        value = QUICK.curve_interval if key == "eval_interval" else getattr(QUICK, key)
        assert f"default {value}" in helps[key] or (
            key in ("eval_interval", "population_interval")  # None: a tenth of train_steps
            and "default a tenth of --train-steps" in helps[key]
        ), key
    a_file = Experiment(name="x", train_steps=2048)  # eval_interval left out: a tenth
    assert (
        a_file.curve_interval == 204 and a_file.arm_spec("hp")[0]["config"]["eval_interval"] == 204
    )
    flags = experiment_cmds.experiment_from_args(_run_args("--train-steps", "2048"))
    assert flags.curve_interval == 204


def test_stored_runs_keep_the_settings_they_had() -> None:
    """A run stored before a setting existed had that setting's value of then, not today's
    default (re-training: 3 seeds), so it resumes as the same experiment."""
    old = {k: v for k, v in QUICK.to_dict().items() if k != "retrain_seeds"}
    assert Experiment.from_dict(old).retrain_seeds == 3
    assert Experiment.from_dict(QUICK.to_dict()) == QUICK
    assert Experiment.from_dict({**QUICK.to_dict(), "eval_interval": 10_000}).digest() == (
        QUICK.digest()
    )


def test_early_stopping_without_curve_points_is_refused() -> None:
    with pytest.raises(ExperimentError, match="eval_interval=5000 > train_steps=2048"):
        QUICK.with_overrides(train_steps=2048, eval_interval=5000, early_stopping="median")
    QUICK.with_overrides(train_steps=2048, early_stopping="median")  # a tenth: points to judge
    args = _run_args("--retrain-seeds", "0", "--trials", "3")
    assert experiment_cmds.experiment_from_args(args).retrain_seeds == 0


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_defines_three_comparable_arms(path: Path) -> None:
    exp = load_experiment(path)
    configs = {}
    for arm in exp.arms:
        spec, seeds = exp.arm_spec(arm)
        StudySpec.model_validate(spec)
        assert spec["name"] == f"{exp.name}-{arm}"
        assert spec["max_trials"] == (exp.ht_seeds if arm == "ht" else exp.trials)
        assert len(seeds) == (0 if arm == "ht" else 1)
        configs[arm] = spec["config"]
    budget = ("task", "algorithm", "objective", "train_steps", "eval_episodes", "seed")
    assert len({tuple(c[k] for k in budget) for c in configs.values()}) == 1


def test_paper_examples_use_the_paper_settings() -> None:
    exp = load_experiment(ROOT / "examples" / "paper-humanoid-sac.toml")
    assert (exp.algorithm, exp.train_steps, exp.trials, exp.parallel, exp.eval_episodes) == (
        "sac",
        2_000_000,
        1000,
        100,
        50,
    )


def test_searched_fixed_hyperparameters_start_the_hp_search() -> None:
    exp = Experiment(name="x", hyperparameters={"n_epochs": 5, "n_steps": 16, "batch_size": 64})
    ht, _ = exp.arm_spec("ht")
    hp, hp_seeds = exp.arm_spec("hp")
    assert ht["config"]["hyperparameters"] == {"n_epochs": 5, "n_steps": 16, "batch_size": 64}
    assert hp["config"]["hyperparameters"] == {"n_steps": 16, "batch_size": 64}
    assert hp_seeds[0]["parameters"]["n_epochs"] == 5  # HP's first trial is HT's agent


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('name = "x"\ncolour = 1', "colour: unknown key"),
        ('name = "x"\n[budget]\nsteps = 1', "budget.steps: unknown key"),
        ('name = "x"\ntask = "Pong-v5"', "task: unknown task"),
        ('name = "x"\n[search]\ntrials = 0', r"search.trials: .* 1 \(got 0\)"),
        ('name = "x"\n[budget]\ntrain_steps = "9"', r"budget.train_steps: must be a number"),
        ('name = "x"\n[search]\nquasi_random_start = 1', r"search.quasi_random_start: "),
        ('name = "x"\nalgorithm = "dqn"', "algorithm: unknown algorithm"),
        ('name = "X Y"', "name: experiment name .* must be lower-case"),
        ('name = "x"\n[hyperparameters]\nwarp = 9', "hyperparameters.warp: unknown ppo"),
        ('name = "x"\n[hyperparameters]\ngamma = 2', r"hyperparameters.gamma: .* \(got 2\)"),
        ('name = "x"\n[hyperparameters]\npreset = "best"', "hyperparameters.preset: unknown"),
        # The docs/rl.md recipe for the paper's iteration size, with the default batch size.
        (
            'name = "x"\n[hyperparameters]\nn_envs = 30\nn_steps = 1000',
            "hyperparameters: PPO batch_size=64 must .* divide .* 30000: set batch_size to a "
            "divisor such as 50, 60, 75, or to 30000",
        ),
        ("name = ", "Invalid value"),
    ],
)
def test_bad_experiment_files_are_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ExperimentError, match=match):
        load_experiment(path)


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    experiment_cmds.add_parsers(sub, lambda p: None)
    return parser.parse_args(["run", *argv])


def test_flags_define_an_experiment_with_a_stable_name() -> None:
    assert experiment_cmds.experiment_from_args(_run_args()) == QUICK
    a = experiment_cmds.experiment_from_args(_run_args("--trials", "3", "--ht-seeds", "1"))
    b = experiment_cmds.experiment_from_args(_run_args("--ht-seeds", "1", "--trials", "3"))
    c = experiment_cmds.experiment_from_args(_run_args("--trials", "5"))
    assert a == b and a.name.startswith("hopper-v5-ppo-task-") and (a.trials, a.ht_seeds) == (3, 1)
    assert c.name != a.name
    named = experiment_cmds.experiment_from_args(_run_args("--trials", "5", "--name", "mine"))
    assert named.name == "mine" and named.trials == 5
    from_file = experiment_cmds.experiment_from_args(
        _run_args(str(ROOT / "examples" / "quick.toml"), "--train-steps", "1000")
    )
    assert (from_file.name, from_file.train_steps) == ("hopper-ppo-quick", 1000)


def test_a_run_folder_refuses_another_experiment(tmp_path: Path) -> None:
    assert prepare_run_dir(QUICK, tmp_path / "run") is False
    assert prepare_run_dir(QUICK, tmp_path / "run") is True
    with pytest.raises(ExperimentError, match="train_steps: 100000 -> 1000"):
        prepare_run_dir(QUICK.with_overrides(train_steps=1000), tmp_path / "run")
    # The parallelism may change between a run and its resume.
    assert prepare_run_dir(QUICK.with_overrides(parallel=4), tmp_path / "run") is True


def test_run_refuses_what_it_cannot_do(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--workers", "0", "--out", str(tmp_path / "a")]) == 2
    assert main(["run", "--detach", "--out", str(tmp_path / "a")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[search]\ntrials = -1')
    assert main(["run", str(bad)]) == 2
    assert "search.trials: Input should be greater than or equal to 1 (got -1)" in (
        capsys.readouterr().err
    )
    # A folder whose run is going on (its server answers) is not started a second time.
    with LocalServer(tmp_path / "live"):
        assert main(["run", "--out", str(tmp_path / "live"), "--workers", "1"]) == 2
    assert "a run is going on" in capsys.readouterr().err
    assert not (tmp_path / "live" / "experiment.json").exists()


def test_percent_improvement_and_study_names() -> None:
    assert percent(3.0, 2.0) == pytest.approx(50.0)
    assert percent(-1.0, -2.0) == pytest.approx(50.0)  # |reference|: less negative is better
    assert percent(1.0, 0.0) is None and percent(None, 1.0) is None
    assert arm_of_study_name("walker-quick-autorl") == ("walker-quick", "autorl")
    assert arm_of_study_name("walker-quick-hp") == ("walker-quick", "hp")
    assert arm_of_study_name("-ht") is None and arm_of_study_name("plain") is None
