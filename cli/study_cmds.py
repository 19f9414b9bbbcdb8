"""`autorl study list|show|stop|delete|create` and `autorl status`: the SDK from the shell."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

from autorl.client import Client
from rich.console import Console
from rich.table import Table

console = Console()


def client_from(args: argparse.Namespace) -> Client:
    return Client(args.server, token=args.token)


def add_parsers(sub: Any, client_options: Callable[[argparse.ArgumentParser], None]) -> None:
    st = sub.add_parser("status", help="the service's status")
    client_options(st)
    st.set_defaults(func=status)

    study = sub.add_parser("study", help="studies on a server")
    ssub = study.add_subparsers(dest="study_command", required=True)
    p = ssub.add_parser("list", help="list studies")
    client_options(p)
    p.set_defaults(func=list_studies)
    for name, func in (("show", show_study), ("stop", stop_study)):
        p = ssub.add_parser(name, help=f"{name} one study")
        p.add_argument("study", help="study id or name")
        client_options(p)
        p.set_defaults(func=func)
    p = ssub.add_parser("delete", help="delete a study with its trials and artifacts")
    p.add_argument("study", help="study id or name")
    p.add_argument("--force", action="store_true", help="even while trials are active")
    client_options(p)
    p.set_defaults(func=delete_study)
    create = ssub.add_parser("create", help="create an RL study (reward, HP or hand-tuned)")
    add_create_options(create)
    client_options(create)
    create.set_defaults(func=create_study)


def add_create_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="Walker2d-v5")
    p.add_argument("--algorithm", choices=["sac", "ppo"], default="ppo")
    p.add_argument("--search", choices=["reward", "hyperparameters", "none"], default="reward")
    p.add_argument("--objective", choices=["task", "standard"], default="task")
    p.add_argument("--train-steps", type=int, default=20_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-interval", type=int, default=None)
    p.add_argument("--trials", type=int, default=20, help="n_g: agents trained in all")
    p.add_argument("--parallel", type=int, default=2, help="n_mc: agents trained at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--box", choices=["default", "paper"], default="default")
    p.add_argument(
        "--preset",
        choices=["default", "paper"],
        default="default",
        help="hand-tuned hyperparameters: today's default, or the paper's PPO (docs/rl.md)",
    )
    p.add_argument(
        "--hyperparameter",
        "-H",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="fix a hyperparameter (SB3 name; VALUE as JSON, e.g. -H n_envs=30); repeatable",
    )
    p.add_argument(
        "--quasi-random-start",
        action="store_true",
        help="the paper's protocol: no seed trial, the first n_mc trials quasi-random",
    )
    p.add_argument("--name", default=None)
    p.add_argument(
        "--early-stopping",
        choices=["none", "median", "asha"],
        default="none",
        help="stop unpromising trials from their learning curves (needs --eval-interval > 0)",
    )


def status(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        st = c.status()
    if args.json:
        print(st.model_dump_json(indent=2))
        return 0
    lat = st.suggestion_latency_ms
    console.print(
        f"autorl {st.version} on {st.database}, up {st.uptime_seconds:.0f}s; "
        f"{len(st.workers)} workers seen; {st.completed_per_hour:.1f} trials/h; "
        f"suggest p50 {lat.get('p50')} ms p99 {lat.get('p99')} ms; "
        f"GP fits {st.gp_fits} (failures {st.gp_fit_failures})"
    )
    table = Table("id", "name", "state", "done/max", "active", "queued", "best")
    for s in st.studies:
        done = sum(s.counts.get(k, 0) for k in ("completed", "infeasible", "failed"))
        table.add_row(
            str(s.id),
            s.name,
            s.state,
            f"{done}/{s.max_trials}",
            str(s.counts.get("active", 0)),
            str(s.counts.get("queued", 0)),
            _fmt(s.best_value),
        )
    console.print(table)
    return 0


def list_studies(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        page = c.list_studies(limit=1000)
    if args.json:
        print(page.model_dump_json(indent=2))
        return 0
    table = Table("id", "name", "algorithm", "state", "trials", "best")
    for s in page.studies:
        best = s.best_trial.value if s.best_trial else None
        table.add_row(
            str(s.id),
            s.name,
            s.algorithm,
            s.state,
            f"{sum(s.counts.values())}/{s.max_trials}",
            _fmt(best),
        )
    console.print(table)
    return 0


def show_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study = c.lookup_study(args.study)
        trials = c.all_trials(study.id)
    if args.json:
        out = study.model_dump(mode="json")
        out["trials"] = [t.model_dump(mode="json") for t in trials]
        print(json.dumps(out, indent=2))
        return 0
    console.print(
        f"[bold]{study.name}[/] (id {study.id}, {study.state}, {study.algorithm}, "
        f"{study.goal} {study.metric}) config={json.dumps(study.config)}"
    )
    table = Table("#", "state", "value", "worker", "attempt", "parameters")
    for t in trials:
        params = ", ".join(f"{k}={_fmt(v)}" for k, v in t.parameters.items())
        state = t.state + (" (stopped early)" if (t.metrics or {}).get("stopped_early") else "")
        table.add_row(
            str(t.number), state, _fmt(t.value), t.worker_id or "", str(t.attempt), params
        )
    console.print(table)
    return 0


def stop_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study = c.stop_study(c.lookup_study(args.study).id)
    print(study.model_dump_json(indent=2) if args.json else f"study {study.id} is {study.state}")
    return 0


def delete_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study = c.lookup_study(args.study)
        c.delete_study(study.id, force=args.force)
    out = {"id": study.id, "name": study.name, "deleted": True}
    print(json.dumps(out) if args.json else f"study {study.id} ({study.name}) deleted")
    return 0


def create_study(args: argparse.Namespace) -> int:
    from autorl.worker.studies import build_study_spec

    spec, seed_trials = build_study_spec(
        task=args.task,
        algorithm=args.algorithm,
        search=args.search,
        objective=args.objective,
        train_steps=args.train_steps,
        eval_episodes=args.eval_episodes,
        eval_interval=args.eval_interval,
        trials=args.trials,
        parallel=args.parallel,
        seed=args.seed,
        box=args.box,
        name=args.name,
        early_stopping=args.early_stopping,
        preset=args.preset,
        hyperparameters=parse_assignments(args.hyperparameter),
        quasi_random_start=args.quasi_random_start,
    )
    with client_from(args) as c:
        study = c.create_study(spec)
        for body in seed_trials:
            c.add_trial(study.id, body["parameters"])
        study = c.get_study(study.id)
    print(study.model_dump_json(indent=2) if args.json else study.id)
    return 0


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """NAME=VALUE pairs, each VALUE read as JSON (a bare word stays a string)."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--hyperparameter {item!r}: use NAME=VALUE, e.g. n_envs=30")
        try:
            out[name] = json.loads(text)
        except json.JSONDecodeError:
            out[name] = text
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
