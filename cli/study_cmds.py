"""`autorl study list|show|stop|delete|create` and `autorl status`: the SDK from the shell
(`autorl study export|import`: study_file_cmds.py)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from rich.table import Table
from rich.text import Text

from autorl.client import Client, Conflict, UnexpectedResponse, walk_pages
from autorl.client import formatting as fmt
from autorl.client.models import (
    FINISHED_STATES,
    Study,
    StudyPage,
    StudyStatus,
    Trial,
    TrialPage,
)
from autorl.rl.algorithms import ALGORITHMS
from autorl.rl.studies import EARLY_STOPPING

from . import study_file_cmds, task_cmds
from .console import console
from .options import server_url

M = TypeVar("M", bound=BaseModel)
# An item of a server's answer that does not fit the wire models: shown as far as it goes.
Raw = dict[str, Any]


def client_from(args: argparse.Namespace) -> Client:
    return Client(server_url(args), token=args.token)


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
    study_file_cmds.add_parsers(ssub, client_options)


def add_create_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task",
        default="Walker2d-v5",
        help="a built-in task, or any gymnasium env id declared with --component (and the other "
        "env flags)",
    )
    p.add_argument(
        "--algorithm",
        choices=list(ALGORITHMS),
        default="ppo",
        help="the learner (docs/rl.md#algorithms: SB3 and sb3-contrib, Box actions)",
    )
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
        choices=list(EARLY_STOPPING),
        default="none",
        help="stop unpromising trials from their learning curves (needs --eval-interval > 0)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="checkpoint each trial every STEPS training steps; a trial leased again resumes "
        "from its latest checkpoint (default: no checkpoints)",
    )
    p.add_argument(
        "--checkpoint-replay-buffer",
        action="store_true",
        help="off-policy learners: keep the replay buffer in each checkpoint, for an exact "
        "resume (large); without it a resumed run refills an empty buffer",
    )
    p.add_argument(
        "--population",
        choices=["none", "pbt", "pb2"],
        default="none",
        help="population-based training of the reward weights (--search reward): --trials "
        "members trained at once, the worst copying the best every --population-interval steps",
    )
    p.add_argument(
        "--population-interval",
        type=int,
        default=None,
        metavar="STEPS",
        help="steps between a member's decisions (default a tenth of --train-steps)",
    )
    p.add_argument(
        "--population-hyperparameter",
        action="append",
        default=[],
        metavar="NAME",
        help="a hyperparameter the population evolves too (repeatable; learning_rate)",
    )
    task_cmds.add_env_options(p)


def status(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        try:
            st = c.status()
        except UnexpectedResponse as exc:
            return _odd_status(exc, args.json)
    if args.json:
        print(st.model_dump_json(indent=2))
        return 0
    lat = st.suggestion_latency_ms
    p50, p99 = lat.get("p50"), lat.get("p99")
    suggest = (
        "no suggestions made yet"
        if p50 is None
        else f"suggest p50 {fmt.number(p50)} ms p99 {fmt.number(p99)} ms"
    )
    console.print(
        f"autorl {st.version} on {st.database}, up {st.uptime_seconds:.0f}s; "
        f"{len(st.workers)} workers seen; {st.completed_per_hour:.1f} trials/h; {suggest}; "
        f"GP fits {st.gp_fits} (failures {st.gp_fit_failures})"
    )
    _print_status_studies(st.studies)
    return 0


def _print_status_studies(studies: Sequence[StudyStatus | Raw]) -> None:
    table = Table("id", "name", "state", "done/max", "active", "queued", "best")
    for s in studies:
        if not isinstance(s, StudyStatus):
            table.add_row(*_raw_cells(s, "id", "name", "state"), "?", "?", "?", "(unreadable)")
            continue
        # Stopped trials count too: the study is done when all its trials are finished.
        done = sum(s.counts.get(k, 0) for k in FINISHED_STATES)
        table.add_row(
            str(s.id),
            s.name,
            s.state,
            f"{done}/{s.max_trials}",
            str(s.counts.get("active", 0)),
            str(s.counts.get("queued", 0)),
            fmt.number(s.best_value),
        )
    console.print(table)
    for s in studies:
        if isinstance(s, StudyStatus) and s.waiting_for:
            console.print(f"study {s.id} ({s.name}): {waiting_text(s.waiting_for)}")


def waiting_text(requires: Sequence[str]) -> str:
    """What a study that no worker can serve waits for, in words (the dashboard says the same)."""
    return f"waiting for a worker with {', '.join(requires)}"


def _odd_status(exc: UnexpectedResponse, as_json: bool) -> int:
    """The status answer does not fit the wire models: print what it says."""
    if as_json and exc.payload is not None:
        print(json.dumps(exc.payload, indent=2))
        return 0
    _warn(f"the server's status does not fit the wire format ({exc.reason})")
    payload = exc.payload if isinstance(exc.payload, dict) else {}
    console.print(" ".join(_raw_cells(payload, "version", "database")))
    _print_status_studies(_parsed(payload.get("studies"), StudyStatus, "study"))
    return 0


def list_studies(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        studies = _all_studies(c)
    if args.json:
        # The shape of a page of the API (all of them in one), unreadable studies included.
        print(json.dumps({"studies": [_dump(s) for s in studies], "total": len(studies)}, indent=2))
        return 0
    table = Table("id", "name", "algorithm", "state", "trials", "best")
    for s in studies:
        if not isinstance(s, Study):
            table.add_row(*_raw_cells(s, "id", "name", "algorithm", "state"), "?", "(unreadable)")
            continue
        best = s.best_trial.value if s.best_trial else None
        table.add_row(
            str(s.id),
            s.name,
            s.algorithm,
            s.state,
            f"{sum(s.counts.values())}/{s.max_trials}",
            fmt.number(best),
        )
    console.print(table)
    return 0


def show_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study = _lookup(c, args.study)
        trials = _all_trials(c, int(_field(study, "id")))
    if args.json:
        out = _dump(study)
        out["trials"] = [_dump(t) for t in trials]
        print(json.dumps(out, indent=2))
        return 0
    head = _raw_cells(_dump(study), "name", "id", "state", "algorithm", "goal", "metric")
    line = Text(fmt.text(head[0]), style="bold")
    line.append(fmt.text(f" (id {head[1]}, {head[2]}, {head[3]}, {head[4]} {head[5]}) "))
    line.append(fmt.text(f"config={json.dumps(_field(study, 'config'))}"))
    console.print(line)
    table = Table("#", "state", "value", "worker", "attempt", "parameters")
    for t in trials:
        if not isinstance(t, Trial):
            table.add_row(*_raw_cells(t, "number", "state"), "(unreadable)", "?", "?", "?")
            continue
        params = ", ".join(f"{k}={fmt.number(v)}" for k, v in t.parameters.items())
        state = t.state + (" (stopped early)" if (t.metrics or {}).get("stopped_early") else "")
        table.add_row(
            str(t.number), state, fmt.number(t.value), t.worker_id or "", str(t.attempt), params
        )
    console.print(table)
    return 0


def stop_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study_id = int(_field(_lookup(c, args.study), "id"))
        try:
            study: Study | Raw = c.stop_study(study_id)
        except UnexpectedResponse as exc:  # stopped; only the answer is odd
            if not isinstance(exc.payload, dict):
                raise
            study = exc.payload
    out = _dump(study)
    print(
        json.dumps(out, indent=2)
        if args.json
        else fmt.text(f"study {out.get('id')} is {out.get('state')}")
    )
    return 0


def delete_study(args: argparse.Namespace) -> int:
    with client_from(args) as c:
        study = c.lookup_study(args.study)
        try:
            c.delete_study(study.id, force=args.force)
        except Conflict:  # the server's message names its query parameter, not the flag
            print(
                f"autorl: study {study.id} ({study.name}) has active trials: stop it (autorl "
                "study stop) and let them finish, or delete it anyway with --force (their "
                "workers then stop)",
                file=sys.stderr,
            )
            return 1
    out = {"id": study.id, "name": study.name, "deleted": True}
    print(json.dumps(out) if args.json else fmt.text(f"study {study.id} ({study.name}) deleted"))
    return 0


def create_study(args: argparse.Namespace) -> int:
    from autorl.rl.studies import build_study_spec, validate_config

    env = task_cmds.env_from_args(args)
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
        checkpoint_every=args.checkpoint_every,
        checkpoint_replay_buffer=args.checkpoint_replay_buffer,
        population=args.population,
        population_interval=args.population_interval,
        population_hyperparameters=args.population_hyperparameter,
        env=env,
    )
    task_cmds.check_declared(validate_config(spec["config"]).resolved_task, skip=args.no_check)
    with client_from(args) as c:
        try:
            study = c.create_study(spec)
        except Conflict:
            if c.find_study(spec["name"]) is None:  # another conflict than the name
                raise
            print(
                f"autorl: a study named {fmt.text(spec['name'])} exists already (see `autorl study "
                "show` for its settings): give this one another --name, or delete that one "
                "first (autorl study delete)",
                file=sys.stderr,
            )
            return 1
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


# --- answers read leniently: one odd study or trial must not hide the others ------------------
# (a study stored by an older server may no longer fit the wire models; the SDK then raises
# UnexpectedResponse with the decoded answer, from which these keep every item that parses)


def _all_studies(c: Client, *, warn: bool = True) -> list[Study | Raw]:
    def fetch(offset: int) -> StudyPage:
        return c.list_studies(offset=offset, limit=1000)

    return _pages(fetch, "studies", Study, what="study", warn=warn)


def _all_trials(c: Client, study_id: int) -> list[Trial | Raw]:
    def fetch(offset: int) -> TrialPage:
        return c.list_trials(study_id, offset=offset)

    return _pages(fetch, "trials", Trial, what="trial")


def study_id(c: Client, ref: str) -> tuple[int, str]:
    """The id and name of the study `ref` names (its id or its name), even if the rest of it
    does not fit the wire models; NotFound if there is none."""
    study = _lookup(c, ref)
    return int(_field(study, "id")), str(_field(study, "name"))


def _lookup(c: Client, ref: str) -> Study | Raw:
    """A study by id or name, as far as it can be read; NotFound if there is none."""
    if not ref.isdigit():
        named = [s for s in _all_studies(c, warn=False) if _field(s, "name") == ref]
        if not named:
            return c.lookup_study(ref)  # raises NotFound, with the SDK's message
        ref = str(_field(named[0], "id"))
    try:
        return c.get_study(int(ref))
    except UnexpectedResponse as exc:
        if not isinstance(exc.payload, dict) or not isinstance(exc.payload.get("id"), int):
            raise
        _warn(f"study {ref} ({exc.payload.get('name')!r}): {exc.reason}")
        return exc.payload


def _pages(
    fetch: Callable[[int], StudyPage | TrialPage],
    key: str,
    model: type[M],
    *,
    what: str,
    warn: bool = True,
) -> list[M | Raw]:
    def lenient(offset: int) -> tuple[list[M | Raw], int]:
        try:
            page = fetch(offset)
            return list(getattr(page, key)), page.total
        except UnexpectedResponse as exc:
            payload = exc.payload if isinstance(exc.payload, dict) else {}
            if not isinstance(payload.get(key), list) or not isinstance(payload.get("total"), int):
                raise
            return _parsed(payload[key], model, what, warn=warn), payload["total"]

    return list(walk_pages(lenient))


def _parsed(raw: object, model: type[M], what: str, *, warn: bool = True) -> list[M | Raw]:
    """Each item of a list that parses as `model`, and the raw dict of each that does not (said
    on stderr unless `warn` is False)."""
    out: list[M | Raw] = []
    for item in raw if isinstance(raw, list) else []:
        try:
            out.append(model.model_validate(item))
        except ValidationError as exc:
            d = item if isinstance(item, dict) else {}
            if warn:
                name = f" ({d['name']!r})" if "name" in d else ""
                _warn(f"{what} {d.get('id', '?')}{name}: {UnexpectedResponse.describe(exc)}")
            out.append(d)
    return out


def _field(item: BaseModel | Raw, name: str) -> Any:
    return getattr(item, name, None) if isinstance(item, BaseModel) else item.get(name)


def _dump(item: BaseModel | Raw) -> dict[str, Any]:
    return item.model_dump(mode="json") if isinstance(item, BaseModel) else dict(item)


def _raw_cells(item: Raw, *keys: str) -> list[str]:
    return [fmt.number(item.get(k)) for k in keys]


def _warn(message: str) -> None:
    print(f"autorl: warning: {fmt.text(message)}", file=sys.stderr)
