"""`autorl run`: an experiment's arms (three, or four with reward PBT) from creation to report.

Local mode (no server given): the run folder `<out>/` holds the SQLite database, the logs, the
workers' outbox, report.json and plots/. The runner starts the embedded server and N workers,
shows the progress, and when every arm is done writes the report and stops them. Ctrl-C stops
the workers first (each gives its trial back to the queue) and then the server; running the
same command again finds the studies by name and carries on: completed trials stay, and given
back trials are trained again from the start, so nothing is lost and nothing completes twice.

Server mode: the studies are created on that server (or found there, when resuming) and the
runner waits for workers anywhere to finish them, or returns at once with `detach`.
"""

from __future__ import annotations

import json
import logging
import secrets
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console

from autorl.client import Client, ServerUnavailable
from autorl.client import formatting as fmt
from autorl.client.models import ParameterSpec, Study
from autorl.server.process import is_loopback

from .experiment import Experiment, ExperimentError
from .launchers import Launcher, WorkerSpec
from .processes import LocalServer, ProcessError, WorkerPool, running_server_url
from .progress import LiveView, PlainView, Snapshot, Tracker
from .report import ArmData, build_report, fetch_experiment, print_report
from .retrain import ensure_retrain_studies, fetch_retrain

log = logging.getLogger("autorl.experiments")

EXPERIMENT_FILE = "experiment.json"
REPORT_FILE = "report.json"
PLOTS_DIR = "plots"


@dataclass
class RunOptions:
    run_dir: Path
    workers: int
    server: str | None = None  # None: the embedded server on the run folder's database
    token: str | None = None
    detach: bool = False
    top: int = 5
    poll_s: float = 2.0
    plain_every_s: float = 30.0
    live: bool | None = None  # None: a live table on a terminal, plain lines elsewhere
    launcher: type[Launcher] = WorkerPool  # where the workers run (experiments/launchers.py)
    launcher_options: Any = None  # its own options (Launcher.from_args)
    # The embedded server's address. None: loopback, or this host's name when the launcher's
    # workers run elsewhere (then with a token of its own).
    listen: str | None = None


# --- the run folder and the studies -----------------------------------------------------------


def prepare_run_dir(experiment: Experiment, run_dir: Path) -> bool:
    """Create the run folder or check that it holds this experiment; True when resuming."""
    path = run_dir / EXPERIMENT_FILE
    if path.exists():
        stored = Experiment.from_dict(json.loads(path.read_text()))
        experiment.check_same(stored)
        resuming = True
    else:
        resuming = False
    run_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(experiment.to_dict(), indent=2))
    return resuming


def _comparable(spec: dict[str, Any]) -> dict[str, Any]:
    config = {k: v for k, v in spec["config"].items() if k != "experiment"}
    params = [ParameterSpec.model_validate(p).model_dump(exclude_none=True) for p in spec["params"]]
    return {
        "config": config,
        "parameters": params,
        "max_trials": spec["max_trials"],
        "seed": spec["seed"],
        "algorithm": spec["algorithm"],
    }


def _check_study(study: Study, spec: dict[str, Any]) -> None:
    mine = _comparable({**spec, "params": spec["parameters"]})
    theirs = _comparable(
        {
            "config": study.config,
            "params": [p.model_dump() for p in study.parameters],
            "max_trials": study.max_trials,
            "seed": study.seed,
            "algorithm": study.algorithm,
        }
    )
    changed = sorted(k for k in mine if mine[k] != theirs[k])
    if changed:
        raise ExperimentError(
            f"study {study.name!r} (id {study.id}) exists with other settings ({', '.join(changed)}"
            "); give the experiment another name (--name) to start afresh"
        )


def ensure_studies(client: Client, experiment: Experiment) -> tuple[dict[str, Study], list[str]]:
    """Find each arm's study by name or create it with its seed trials. Returns the studies and
    the arms that were created now."""
    studies, created = {}, []
    for arm in experiment.arms:
        spec, seeds = experiment.arm_spec(arm)
        study = client.find_study(spec["name"])
        if study is None:
            study = client.create_study(spec)
            created.append(arm)
        else:
            _check_study(study, spec)
        # Seed trials missing after a create that was interrupted before they were added.
        have = sum(1 for t in client.iter_trials(study.id) if t.is_seed)
        if study.state == "running":
            for body in seeds[have:]:
                client.add_trial(study.id, body["parameters"])
        studies[arm] = client.get_study(study.id)
    return studies, created


def release_orphans(client: Client, studies: dict[str, Study]) -> int:
    """Give back the trials that are still leased to workers of an earlier local run that died
    without releasing them (killed outright): no worker is alive yet, so they are orphans."""
    released = 0
    for study in studies.values():
        for trial in client.iter_trials(study.id, state="active"):
            if trial.worker_id:
                client.release(trial.id, trial.worker_id)
                released += 1
    return released


# --- watching ---------------------------------------------------------------------------------


def watch(
    client: Client,
    studies: dict[str, Study],
    console: Console,
    opts: RunOptions,
    *,
    title: str,
    pool: Launcher | None = None,
    server: LocalServer | None = None,
) -> Snapshot:
    """Show progress until every arm is done (or stopped)."""
    tracker = Tracker(client, studies, local_workers=pool.alive() if pool else None)
    live = console.is_terminal if opts.live is None else opts.live
    view = LiveView(console, title) if live else PlainView(console, title, opts.plain_every_s)
    with view:
        while True:
            if server is not None and not server.alive():
                raise ProcessError(f"the server died; see {server.log_path}")
            if pool is not None:
                pool.check()
                tracker.local_workers = pool.alive()
            try:
                snap = tracker.snapshot()
            except ServerUnavailable as exc:
                log.warning("cannot reach the server (%s); still waiting", exc)
                time.sleep(opts.poll_s)
                continue
            view.update(snap)
            if snap.finished or (pool is not None and pool.done):
                return snap
            time.sleep(opts.poll_s)


def save_report(report: dict[str, Any], arms: dict[str, ArmData], out_dir: Path) -> None:
    """report.json and plots/ (when matplotlib is installed: the `report` extra)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        from .plots import importance_plot, write_plots
    except ImportError as exc:
        log.warning("no plots (%s): pip install 'autorl[report]'", exc)
        report["plots"] = []
    else:
        plots = write_plots(arms, out_dir / PLOTS_DIR)
        extra = importance_plot(
            report.get("importance") or {}, out_dir / PLOTS_DIR / "parameter_importance.png"
        )
        report["plots"] = [str(p) for p in [*plots, *([extra] if extra else [])]]
    (out_dir / REPORT_FILE).write_text(json.dumps(report, indent=2))


def experiment_report(
    client: Client, name: str, top: int
) -> tuple[dict[str, Any], dict[str, ArmData]]:
    """The report of experiment `name` with what the search alone cannot say: the parameters'
    importance and, where they exist, the re-trained configurations (experiments/analysis.py)."""
    from .analysis import importance_report, retrain_summary

    arms = fetch_experiment(client, name)
    report = build_report(arms, name=name, top=top)
    report["seed"] = next(iter(arms.values())).study.seed
    try:
        report["importance"] = importance_report(arms)
    except ImportError as exc:  # scikit-learn: the `report` extra
        log.warning("no parameter importance (%s): pip install 'autorl[report]'", exc)
        report["importance"] = {}
    retrain = fetch_retrain(client, name)
    report["retrain"] = retrain_summary(retrain) if retrain else None
    return report, arms


def write_results(client: Client, name: str, run_dir: Path, top: int) -> dict[str, Any]:
    """report.json and plots/ in the run folder, from the server's data."""
    report, arms = experiment_report(client, name, top)
    save_report(report, arms, run_dir)
    return report


def _say(console: Console, text: str) -> None:
    # Messages that tests and scripts read: never wrapped at the console's width.
    console.print(text, soft_wrap=True, highlight=False)


def _title(experiment: Experiment, where: str) -> str:
    return (
        f"{experiment.name}: {experiment.task} {experiment.algorithm.upper()}, "
        f"objective {experiment.objective}, {experiment.train_steps} steps/trial ({where})"
    )


def _retrain_title(experiment: Experiment, where: str) -> str:
    return (
        f"{experiment.name}: re-training each arm's best on "
        f"{fmt.count(experiment.retrain_seeds, 'fresh seed')} ({where})"
    )


def _finish(client: Client, experiment: Experiment, opts: RunOptions, console: Console) -> None:
    from .analysis import print_importance, print_retrain

    report = write_results(client, experiment.name, opts.run_dir, opts.top)
    print_report(report, console)
    print_importance(report["importance"], console)
    print_retrain(report["retrain"], console)
    _say(console, f"report: {opts.run_dir / REPORT_FILE}; plots: {opts.run_dir / PLOTS_DIR}/")


# --- the two modes ----------------------------------------------------------------------------


def _local_server(opts: RunOptions) -> LocalServer:
    """The embedded server, where the launcher's workers reach it: on another address than
    loopback it has a fresh token (handed to the workers, never shown)."""
    remote = opts.launcher.remote
    host = opts.listen or (socket.getfqdn() if remote else "127.0.0.1")
    token = secrets.token_urlsafe(32) if remote or not is_loopback(host) else None
    return LocalServer(opts.run_dir, host=host, token=token)


def run_local(experiment: Experiment, opts: RunOptions, console: Console) -> int:
    other = running_server_url(opts.run_dir)
    if other is not None:
        raise ProcessError(
            f"a run is going on in {opts.run_dir} (its server answers at {other}); "
            "stop it first, or watch it with: autorl run ... --server " + other
        )
    resuming = prepare_run_dir(experiment, opts.run_dir)
    server = _local_server(opts)
    pool: Launcher | None = None
    try:
        url = server.start()
        with Client(url, token=server.token, retries=2) as client:
            studies, _ = ensure_studies(client, experiment)
            orphans = release_orphans(client, studies)
            done = sum(s.counts.get("completed", 0) for s in studies.values())
            if resuming:
                _say(
                    console,
                    f"resuming {experiment.name} in {opts.run_dir}: {done} trials done"
                    + (f", {orphans} given back" if orphans else ""),
                )
            for phase in ("search", "retrain"):
                if phase == "retrain":  # the search is done: its best configurations are known
                    studies = ensure_retrain_studies(client, experiment)
                    if pool is None:  # no live worker yet: any leased trial is an orphan
                        release_orphans(client, studies)
                if any(s.state == "running" for s in studies.values()):
                    if pool is None:
                        spec = WorkerSpec(url, opts.workers, opts.run_dir, token=server.token)
                        pool = opts.launcher(spec, opts.launcher_options)
                        pool.start()
                    titled = _title if phase == "search" else _retrain_title
                    title = titled(experiment, pool.describe())
                    watch(client, studies, console, opts, title=title, pool=pool, server=server)
            if pool is not None:
                pool.stop()  # before the report: the workers are done
            _finish(client, experiment, opts, console)
        return 0
    except KeyboardInterrupt:
        _say(
            console,
            "\nstopping: the workers give their trials back; run the same command to resume",
        )
        return 130
    finally:  # Launcher.stop is idempotent
        if pool is not None:
            pool.stop()
        server.stop()


def run_remote(experiment: Experiment, opts: RunOptions, console: Console) -> int:
    assert opts.server is not None
    prepare_run_dir(experiment, opts.run_dir)
    pool: Launcher | None = None
    with Client(opts.server, token=opts.token) as client:
        studies, created = ensure_studies(client, experiment)
        for arm, study in studies.items():
            verb = "created" if arm in created else "found"
            _say(console, f"{verb} study {study.id} {study.name} ({study.max_trials} trials)")
        if opts.detach:
            _say(
                console,
                f"start workers anywhere with: autorl-worker --server {opts.server}; "
                f"then: autorl report {experiment.name} --server {opts.server}",
            )
            return 0
        try:
            if opts.workers > 0:
                spec = WorkerSpec(opts.server, opts.workers, opts.run_dir, token=opts.token)
                pool = opts.launcher(spec, opts.launcher_options)
                pool.start()
            watch(client, studies, console, opts, title=_title(experiment, opts.server), pool=pool)
            # Workers started with --exit-when-idle may have left by now: start them again.
            retrain = ensure_retrain_studies(client, experiment)
            if retrain:
                title = _retrain_title(experiment, opts.server)
                watch(client, retrain, console, opts, title=title, pool=pool)
            if pool is not None:
                pool.stop()
            _finish(client, experiment, opts, console)
        except KeyboardInterrupt:
            _say(
                console,
                f"\nstopped waiting; the studies go on at {opts.server} "
                "(run the same command to watch them again)",
            )
            return 130
        finally:
            if pool is not None:
                pool.stop()
    return 0


def _say_population_workers(experiment: Experiment, opts: RunOptions, console: Console) -> None:
    # PBT's rule ranks members as they report: members that wait for a worker start when others
    # have finished, and then copy finished networks (trained further than their own).
    needed = experiment.trials
    if "pbt" in experiment.arms and 0 < opts.workers < needed:
        _say(
            console,
            f"note: the PBT arm's {needed} members train at once only with {needed} or more "
            f"workers (this run has {opts.workers}); the others wait and start later",
        )


def run_experiment(experiment: Experiment, opts: RunOptions, console: Console) -> int:
    _say_population_workers(experiment, opts, console)
    if opts.server is None:
        return run_local(experiment, opts, console)
    return run_remote(experiment, opts, console)
