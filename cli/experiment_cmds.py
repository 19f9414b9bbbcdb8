"""`autorl run|report|best|video|evaluate`: experiments and the policies they produce.

Imports stay light here (argparse only): each command imports what it needs when it runs, so
`autorl --help` does not load torch.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from rich.table import Table

from autorl.client import formatting as fmt
from autorl.experiments.launchers import add_launcher_arguments, launcher_from_args
from autorl.rl.algorithms import ALGORITHMS
from autorl.rl.studies import EARLY_STOPPING

from . import task_cmds
from .console import console
from .options import server_named, server_url


def add_parsers(sub: Any, client_options: Callable[[argparse.ArgumentParser], None]) -> None:
    run = sub.add_parser(
        "run",
        help="run an experiment: HT vs HP vs AutoRL (local service and workers, or a server)",
        description="Run the paper's comparison for one task, algorithm and objective. Without "
        "--server: an embedded service on a SQLite file in the run folder and N local workers. "
        "Running the same command again resumes. The flags below override the file's values; "
        "without a file they change the quick experiment's (examples/quick.toml), whose values "
        "are the defaults shown.",
    )
    run.add_argument("experiment", nargs="?", help="experiment TOML file (default: the quick one)")
    run.add_argument(
        "--workers", type=int, default=None, help="how many workers (default: this machine's cores)"
    )
    run.add_argument("--server", default=None, help="create the studies on this server instead")
    run.add_argument("--token", default=os.environ.get("AUTORL_TOKEN"), help="(AUTORL_TOKEN)")
    run.add_argument("--detach", action="store_true", help="with --server: create and return")
    run.add_argument("--out", type=Path, default=None, help="run folder (./autorl-runs/<name>)")
    run.add_argument("--top", type=int, default=5, help="the report's top-k trials")
    run.add_argument("--plain", action="store_true", help="plain progress lines, no live table")
    run.add_argument(
        "--listen",
        default=None,
        metavar="HOST",
        help="the embedded server's address, as the workers reach it (default: loopback; with "
        "--launcher slurm this host's name, and a token of its own)",
    )
    add_experiment_options(run)
    add_launcher_arguments(run)
    run.set_defaults(func=run_cmd)

    conf = sub.add_parser(
        "confirm",
        help="re-train given configurations on many fresh seeds beside a hand-tuned pool",
        description="Train each configuration of a confirmation file (reward weights or "
        "hyperparameters, given or read from a report's winners) on N fresh seeds and the "
        "hand-tuned agent on M, never stopping early; then report each distribution and its "
        "difference from the pool (bootstrap interval, permutation test, detectable effect). "
        "Local service and workers on a SQLite file in the run folder; running the same "
        "command again resumes.",
    )
    conf.add_argument("confirmation", type=Path, help="confirmation TOML file")
    conf.add_argument("--workers", type=int, default=None, help="local workers (default: cores)")
    conf.add_argument("--out", type=Path, default=None, help="run folder (./autorl-runs/<name>)")
    conf.add_argument(
        "--max-trials",
        type=int,
        default=None,
        help="train at most this many more trials, then stop cleanly (a chunk of a long run)",
    )
    conf.add_argument("--plain", action="store_true", help="plain progress lines, no live table")
    conf.set_defaults(func=confirm_cmd)

    rep = sub.add_parser("report", help="an experiment's comparison tables, JSON and plots")
    rep.add_argument("target", help="a run folder, or an experiment or study (id or name)")
    rep.add_argument("--top", type=int, default=5, help="mean and spread over the top k trials")
    rep.add_argument("--out", type=Path, default=None, help="write report.json and plots/ here")
    client_options(rep)
    rep.set_defaults(func=report_cmd)

    cmp = sub.add_parser(
        "compare",
        help="aggregate runs of one experiment with different seeds (and Figure 3)",
        description="Each arm's best and top-k fitness as mean ± 95% interval over the runs, "
        "AutoRL against HT and HP paired by seed, the re-trained comparison, and with runs "
        "optimised for both objectives the paper's Figure 3.",
    )
    cmp.add_argument("runs", nargs="+", type=Path, help="run folders (or their report.json)")
    cmp.add_argument("--out", type=Path, default=None, help="write compare.json here")
    cmp.add_argument(
        "--force",
        action="store_true",
        help="pool runs that are not seeds of one experiment (a run given twice, other "
        "settings), marked in the output",
    )
    cmp.add_argument("--json", action="store_true", help="print JSON instead of tables")
    cmp.set_defaults(func=compare_cmd)

    best = sub.add_parser("best", help="download a study's best policy and its metadata")
    best.add_argument("study", help="study id or name (an experiment name: every arm)")
    best.add_argument("--out", type=Path, required=True, help="folder to write into")
    _run_option(best)
    client_options(best)
    best.set_defaults(func=best_cmd)

    video = sub.add_parser("video", help="render a rollout of a trial's policy (MP4 or GIF)")
    video.add_argument("trial", help="trial id, or a study name (its best trial)")
    video.add_argument("--out", type=Path, default=Path("best.mp4"))
    video.add_argument("--frames", type=int, default=200, help="frames to render (default 200)")
    video.add_argument("--every", type=int, default=4, help="render every k-th step")
    video.add_argument("--width", type=int, default=320)
    video.add_argument("--height", type=int, default=240)
    video.add_argument("--seed", type=int, default=0, help="the episode's reset seed")
    _run_option(video)
    client_options(video)
    video.set_defaults(func=video_cmd)

    ev = sub.add_parser("evaluate", help="re-evaluate a trial's policy and compare")
    ev.add_argument("trial", help="trial id, or a study name (its best trial)")
    ev.add_argument("--episodes", type=int, default=None, help="default: the study's")
    ev.add_argument("--seed", type=int, default=None, help="default: the study's eval seeds")
    _run_option(ev)
    client_options(ev)
    ev.set_defaults(func=evaluate_cmd)


def _run_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", type=Path, default=None, help="a local run folder instead of --server")


def add_experiment_options(p: argparse.ArgumentParser) -> None:
    """The flags that define (or override) the experiment; as for `autorl study create`. Each
    help names its default as the experiment model holds it (the quick experiment's): the model
    imports pydantic and the RL domain, no torch."""
    from autorl.experiments.experiment import QUICK

    def default(key: str) -> str:
        return f"default {getattr(QUICK, key)}"

    p.add_argument("--name", default=None, help="experiment name (names the studies and folder)")
    p.add_argument(
        "--task",
        default=None,
        help=f"{default('task')}; any gymnasium env id declared with --component (env flags)",
    )
    p.add_argument(
        "--algorithm",
        choices=list(ALGORITHMS),
        default=None,
        help=f"{default('algorithm')} (docs/rl.md)",
    )
    p.add_argument(
        "--objective", choices=["task", "standard"], default=None, help=default("objective")
    )
    p.add_argument(
        "--train-steps", type=int, default=None, help=f"per trial ({default('train_steps')})"
    )
    p.add_argument(
        "--eval-episodes", type=int, default=None, help=f"per policy ({default('eval_episodes')})"
    )
    p.add_argument(
        "--eval-interval",
        type=int,
        default=None,
        help="steps between learning-curve points (default a tenth of --train-steps; 0: none)",
    )
    p.add_argument(
        "--trials", type=int, default=None, help=f"n_g of HP and AutoRL ({default('trials')})"
    )
    p.add_argument(
        "--parallel", type=int, default=None, help=f"n_mc per arm ({default('parallel')})"
    )
    p.add_argument("--ht-seeds", type=int, default=None, help=f"HT trials ({default('ht_seeds')})")
    p.add_argument(
        "--retrain-seeds",
        type=int,
        default=None,
        help="fresh seeds each arm's best is re-trained on after the search; 0: none "
        f"({default('retrain_seeds')})",
    )
    p.add_argument("--seed", type=int, default=None, help=f"the study seed ({default('seed')})")
    p.add_argument(
        "--box",
        choices=["default", "paper"],
        default=None,
        help=f"the reward weights' box ({default('box')})",
    )
    p.add_argument(
        "--early-stopping",
        choices=list(EARLY_STOPPING),
        default=None,
        help="stop lagging HP and AutoRL trials from their learning curves "
        f"({default('early_stopping')})",
    )
    p.add_argument(
        "--preset",
        choices=["default", "paper"],
        default=None,
        help=f"hand-tuned hyperparameters ({default('preset')})",
    )
    p.add_argument(
        "--quasi-random-start",
        action="store_true",
        default=None,
        help="the paper's protocol: no seed trials, the first n_mc trials quasi-random",
    )
    p.add_argument(
        "--population",
        choices=["none", "pbt", "pb2"],
        default=None,
        help="a fourth arm: reward PBT (or PB2) with --trials members trained at once, the "
        f"same total steps as AutoRL ({default('population')})",
    )
    p.add_argument(
        "--population-interval",
        type=int,
        default=None,
        help="steps between the PBT arm's decisions (default a tenth of --train-steps)",
    )
    p.add_argument(
        "--population-hyperparameter",
        action="append",
        default=None,
        help="a hyperparameter the PBT arm evolves beside θ (repeatable; learning_rate)",
    )
    task_cmds.add_env_options(p)


# --- run --------------------------------------------------------------------------------------


def experiment_from_args(args: argparse.Namespace) -> Any:
    from autorl.experiments.experiment import QUICK, default_name, load_experiment

    overrides = {
        "task": args.task,
        "algorithm": args.algorithm,
        "objective": args.objective,
        "train_steps": args.train_steps,
        "eval_episodes": args.eval_episodes,
        "eval_interval": args.eval_interval,
        "trials": args.trials,
        "parallel": args.parallel,
        "ht_seeds": args.ht_seeds,
        "retrain_seeds": args.retrain_seeds,
        "seed": args.seed,
        "box": args.box,
        "early_stopping": args.early_stopping,
        "preset": args.preset,
        "quasi_random_start": args.quasi_random_start,
        "population": args.population,
        "population_interval": args.population_interval,
        "population_hyperparameters": args.population_hyperparameter,
        "env": task_cmds.env_from_args(args),
    }
    base = load_experiment(args.experiment) if args.experiment else QUICK
    base = base.with_overrides(**overrides)
    if args.name:
        return base.with_overrides(name=args.name)
    if not args.experiment and base != QUICK:
        # Flags alone: a name of their own, so that the same flags resume the same run.
        name = default_name(base.task, base.algorithm, base.objective, base.digest())
        return base.with_overrides(name=name, description="")
    return base


def _quiet_libraries() -> None:
    # Their INFO lines (font cache, OpenGL accelerator) say nothing a user can act on.
    for name in ("matplotlib", "OpenGL", "PIL"):
        logging.getLogger(name).setLevel(logging.WARNING)


def _sigterm_as_interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run_cmd(args: argparse.Namespace) -> int:
    _quiet_libraries()
    from autorl.experiments.experiment import ExperimentError
    from autorl.experiments.processes import ProcessError
    from autorl.experiments.runner import RunOptions, run_experiment
    from autorl.rl.spec import validate_config
    from autorl.rl.tasks import InvalidConfig

    if args.server is not None:
        from autorl.client._client import check_base_url

        check_base_url(args.server)  # WrongServer before anything is made
    try:
        experiment = experiment_from_args(args)
        config = validate_config(experiment.arm_spec("autorl")[0]["config"])
        task_cmds.check_declared(config.resolved_task, skip=args.no_check)
    except (ExperimentError, InvalidConfig) as exc:
        print(f"autorl run: {fmt.text(exc)}", file=sys.stderr)
        return 2
    workers = args.workers
    if workers is None:
        workers = 0 if args.server else (os.cpu_count() or 1)
    if args.server is None and (workers < 1 or args.detach):
        print(
            "autorl run: a local run needs --workers >= 1 (--detach needs --server)",
            file=sys.stderr,
        )
        return 2
    opts = RunOptions(
        run_dir=args.out or Path("autorl-runs") / experiment.name,
        workers=workers,
        server=args.server,
        token=args.token,
        detach=args.detach,
        top=args.top,
        live=False if args.plain else None,
        listen=args.listen,
    )
    opts.launcher, opts.launcher_options = launcher_from_args(args)
    previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)  # stop as on Ctrl-C
    try:
        return run_experiment(experiment, opts, console)
    except (ExperimentError, ProcessError) as exc:
        print(f"autorl run: {fmt.text(exc)}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)


def confirm_cmd(args: argparse.Namespace) -> int:
    _quiet_libraries()
    from autorl.experiments.confirm import ConfirmOptions, load_confirmation, run_confirm
    from autorl.experiments.experiment import ExperimentError
    from autorl.experiments.processes import ProcessError

    try:
        conf = load_confirmation(args.confirmation)
    except ExperimentError as exc:
        print(f"autorl confirm: {exc}", file=sys.stderr)
        return 2
    workers = os.cpu_count() or 1 if args.workers is None else args.workers
    if workers < 1 or (args.max_trials is not None and args.max_trials < 0):
        print("autorl confirm: --workers must be >= 1 and --max-trials >= 0", file=sys.stderr)
        return 2
    opts = ConfirmOptions(
        run_dir=args.out or Path("autorl-runs") / conf.name,
        workers=workers,
        live=False if args.plain else None,
        max_trials=args.max_trials,
    )
    previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        return run_confirm(conf, opts, console)
    except (ExperimentError, ProcessError) as exc:
        print(f"autorl confirm: {exc}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)


# --- report -----------------------------------------------------------------------------------


def _arm_for(study: Any) -> str:
    search = study.config.get("search")
    return {"none": "ht", "hyperparameters": "hp"}.get(search, "autorl")


def _report_from(client: Any, ref: str, top: int) -> tuple[dict[str, Any], dict[str, Any]]:
    from autorl.experiments.report import build_report, fetch_study, find_experiment
    from autorl.experiments.runner import experiment_report

    name, study = find_experiment(client, ref)
    if name is not None:
        return experiment_report(client, name, top)
    assert study is not None  # find_experiment names an experiment or returns its study
    arm = _arm_for(study)
    arms = {arm: fetch_study(client, study, arm, curves="all" if arm == "ht" else "best")}
    return build_report(arms, name=name, top=top), arms


def report_cmd(args: argparse.Namespace) -> int:
    _quiet_libraries()
    from autorl.experiments.report import print_report
    from autorl.experiments.runner import save_report

    ref, out, args.run = args.target, args.out, None
    if "/" in args.target and not Path(args.target).is_dir() and not server_named(args):
        # A path (no experiment's name has a '/'), not a name to look up on the default server.
        print(
            f"autorl report: no run folder {args.target}{_runs_here()}; an experiment or "
            "study on a server is named without a '/' (with --server URL)",
            file=sys.stderr,
        )
        return 2
    if Path(args.target).is_dir():  # a run folder: its experiment, and the report goes there
        args.run = Path(args.target)
        experiment_file = args.run / "experiment.json"
        if experiment_file.exists():
            ref = json.loads(experiment_file.read_text())["name"]
        out = out or args.run
    with client_for(args) as client:
        report, arms = _report_from(client, ref, args.top)
        if out is not None:
            save_report(report, arms, out)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        from autorl.experiments.analysis import print_importance, print_retrain

        print_report(report, console)
        print_importance(report.get("importance") or {}, console)
        print_retrain(report.get("retrain"), console)
        if out is not None:
            console.print(f"report: {out / 'report.json'}; plots: {out / 'plots'}/")
    return 0


def _read_report(path: Path) -> dict[str, Any]:
    file = path / "report.json" if path.is_dir() else path
    if not file.exists():
        raise ValueError(f"no report in {path} (write one with: autorl report {path})")
    return dict(json.loads(file.read_text()))


def _read_definition(path: Path) -> dict[str, Any] | None:
    """A run folder's experiment definition (experiment.json), for compare's checks."""
    from autorl.experiments.experiment import Experiment

    file = (path if path.is_dir() else path.parent) / "experiment.json"
    if not file.exists():
        return None
    definition = Experiment.from_dict(json.loads(file.read_text())).definition()
    return {k: v for k, v in definition.items() if k != "objective"}  # grouped by it below


def compare_cmd(args: argparse.Namespace) -> int:
    from autorl.experiments.analysis import compare, figure3, print_compare, print_figure3

    try:
        reports = [_read_report(p) for p in args.runs]
        definitions = [_read_definition(p) for p in args.runs]
        by_objective: dict[str, list[tuple[dict[str, Any], dict[str, Any] | None]]] = {}
        for report, definition in zip(reports, definitions, strict=True):
            by_objective.setdefault(str(report.get("objective")), []).append((report, definition))
        result: dict[str, Any] = {
            o: compare([r for r, _ in rs], [d for _, d in rs], force=args.force)
            for o, rs in by_objective.items()
        }
        if {"task", "standard"} <= set(by_objective):
            result["figure3"] = figure3(reports)
    except ValueError as exc:
        print(f"autorl compare: {exc}", file=sys.stderr)
        return 2
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare.json").write_text(json.dumps(result, indent=2))
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for objective in by_objective:
        print_compare(result[objective], console)
    if "figure3" in result:
        print_figure3(result["figure3"], console)
    return 0


# --- policies ---------------------------------------------------------------------------------

RUNS = Path("autorl-runs")  # where `autorl run` puts its run folders by default


def _runs_here() -> str:
    runs = sorted(str(p.parent) for p in RUNS.glob("*/autorl.db"))
    shown = ", ".join(runs[:5]) + (", ..." if len(runs) > 5 else "")
    return f" (run folders here: {shown})" if runs else ""


def unreachable_hint(args: argparse.Namespace) -> str:
    """What to add to "cannot reach" when no server was named: a local run's folder is what a
    user who just ran `autorl run` most likely meant."""
    if server_named(args):
        return ""
    if getattr(args, "command", None) == "report":
        return f"; a local run's report: autorl report autorl-runs/NAME{_runs_here()}"
    if getattr(args, "run", False) is None:
        return f"; a local run's trials: add --run autorl-runs/NAME{_runs_here()}"
    return ""


@contextmanager
def client_for(args: argparse.Namespace) -> Iterator[Any]:
    """A client of --server, or with --run of the run folder's database (its server if the run
    is going on, else a temporary one)."""
    from autorl.client import Client
    from autorl.experiments.processes import LocalServer, running_server_url

    if args.run is None:
        with Client(server_url(args), token=args.token) as c:
            yield c
        return
    if not (args.run / "autorl.db").exists():
        raise SystemExit(f"autorl: {args.run} is not a run folder (no autorl.db)")
    url = running_server_url(args.run)
    server = None
    if url is None:
        server = LocalServer(args.run)
        url = server.start()
    try:
        with Client(url) as c:
            yield c
    finally:
        if server is not None:
            server.stop()


def best_cmd(args: argparse.Namespace) -> int:
    from autorl.client import NotFound
    from autorl.experiments.artifacts import save_best
    from autorl.experiments.experiment import ARMS
    from autorl.experiments.report import find_experiment

    with client_for(args) as c:
        try:
            targets = [(c.lookup_study(args.study), args.out)]
        except NotFound:
            name, _ = find_experiment(c, args.study)
            targets = []
            for arm in ARMS:
                study = c.find_study(f"{name}-{arm}")
                if study is not None:
                    targets.append((study, args.out / arm))
        saved = []
        for study, out in targets:
            trial, paths = save_best(c, study, out)
            saved.append({"study": study.name, "trial_id": trial.id, "fitness": trial.value})
            saved[-1].update({k: str(v) for k, v in paths.items()})
            # The best measured policy, even one stopped early; but say that it trained less.
            metrics = trial.metrics or {}
            saved[-1]["stopped_early"] = bool(metrics.get("stopped_early"))
            saved[-1]["train_steps"] = metrics.get("train_steps")
            saved[-1]["budget_steps"] = study.config.get("train_steps")
    if args.json:
        print(json.dumps(saved, indent=2))
    else:
        for s in saved:
            note = ""
            if s["stopped_early"]:
                note = f", stopped early at {s['train_steps']:.0f} of {s['budget_steps']} steps"
            if "sb3_model" in s:  # built here from the safe parts, for SB3's own tools
                note += f"; SB3's own format (pickles): {s['sb3_model']}"
            if "schedule" in s:  # a population member: its θ over steps and its lineage
                note += f"; its reward schedule and lineage: {s['schedule']}"
            console.print(
                f"{s['study']}: trial {s['trial_id']} (fitness {fmt.number(s['fitness'])}) "
                f"-> {s['policy']}{note}"
            )
    return 0


def video_cmd(args: argparse.Namespace) -> int:
    _quiet_libraries()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from autorl.experiments.artifacts import download_policy, resolve_trial
    from autorl.experiments.video import record
    from autorl.rl.spec import validate_config
    from autorl.worker.evaluation import load_policy

    with client_for(args) as c:
        trial = resolve_trial(c, args.trial)
        study = c.get_study(trial.study_id)
        policy = load_policy(download_policy(c, trial), study.config, trial.parameters)
    try:
        result = record(
            policy,
            validate_config(study.config).resolved_task,
            args.out,
            frames=args.frames,
            every=args.every,
            width=args.width,
            height=args.height,
            seed=args.seed,
        )
    except ImportError as exc:
        print(f"autorl video: {exc}; pip install 'autorl[report]'", file=sys.stderr)
        return 2
    out = {
        "path": str(result.path),
        "trial_id": trial.id,
        "frames": result.frames,
        "steps": result.steps,
        "fps": result.fps,
        "return": result.episode_return,
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        console.print(
            f"{result.path}: trial {trial.id} of {study.name}, {result.frames} frames of "
            f"{result.steps} steps at {result.fps:.1f} fps"
        )
    return 0


def evaluate_cmd(args: argparse.Namespace) -> int:
    from autorl.experiments.artifacts import reevaluate, resolve_trial

    with client_for(args) as c:
        trial = resolve_trial(c, args.trial)
        result = reevaluate(c, trial, episodes=args.episodes, seed=args.seed)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    where = "the trial's own episodes" if result["same_episodes"] else "other episodes"
    table = Table(
        "metric",
        "recorded",
        "re-evaluated",
        "difference",
        title=f"trial {trial.id} ({result['study']} #{trial.number}): "
        f"{result['episodes']} episodes, {where}",
        title_justify="left",
    )
    for key, row in result["comparison"].items():
        table.add_row(
            key, *(fmt.number(row[k], 6) for k in ("recorded", "evaluated", "difference"))
        )
    console.print(table)
    return 0
