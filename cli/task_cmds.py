"""`autorl task check`, and the flags that declare an env on `autorl study create` / `autorl run`.

An env that is not a built-in task is declared by its id (`--task`) and these flags, the same
fields as an experiment file's `[env]` table (rl/envs.py). `autorl task check ENV_ID` steps the
env with random actions and proposes the declaration. Imports stay light: gymnasium only inside
the commands that step an env.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from rich.table import Column, Table
from rich.text import Text

from .console import console


def add_parsers(sub: Any) -> None:
    task = sub.add_parser("task", help="look at a gymnasium env before tuning its reward")
    tsub = task.add_subparsers(dest="task_command", required=True)
    check = tsub.add_parser(
        "check",
        help="step an env with random actions: its info keys, reward terms and objectives",
        description="Make ENV_ID as a worker would (the --gym-package modules imported first), "
        "step it with random actions, and print the info keys it reports with their ranges, "
        "which of them add up to the reward (a components table to paste), the residual, and "
        "per-episode statistics that could serve as the task objective. Exit status 0 when "
        "the env runs, 2 with a one-line reason when it cannot be made or has no Box actions.",
    )
    check.add_argument("env_id", help="a gymnasium env id, e.g. Pusher-v5")
    add_make_options(check)
    check.add_argument("--steps", type=int, default=500, help="random steps (default 500)")
    check.add_argument("--seed", type=int, default=0, help="the env's and actions' seed")
    check.add_argument("--json", action="store_true", help="print JSON instead of tables")
    check.set_defaults(func=check_cmd)


def add_make_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--gym-package",
        action="append",
        default=None,
        metavar="PKG",
        help="a module the worker imports before gymnasium.make (it registers the env); repeatable",
    )
    p.add_argument(
        "--env-kwarg",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="a gymnasium.make keyword argument (VALUE as JSON); repeatable",
    )


def add_env_options(p: argparse.ArgumentParser) -> None:
    """Flags that declare the env `--task` names when it is not a built-in task."""
    add_make_options(p)
    p.add_argument(
        "--component",
        action="append",
        default=None,
        metavar="NAME=INFO_KEY",
        help="a reward term: the info key that reports it (signed as the env reports it), or "
        "a number for a constant per step; repeatable (declares the env)",
    )
    p.add_argument(
        "--component-box",
        action="append",
        default=None,
        metavar="NAME=MIN,MAX[,log]",
        help="the search box of a component's multiplier (default linear 0,2); repeatable",
    )
    p.add_argument(
        "--complete",
        action="store_true",
        default=None,
        help="the components are the whole reward: a trial where they do not add up to it "
        "is infeasible (without it, what they leave out keeps weight 1 as the residual)",
    )
    p.add_argument(
        "--task-objective",
        default=None,
        metavar="SPEC",
        help="the env's task objective: return (default), distance, height, "
        "info:KEY[:REDUCE] (REDUCE: sum, mean, final, max, min, final_minus_initial) or "
        "function:pkg.module:function",
    )
    p.add_argument(
        "--env-gpu",
        action="store_true",
        default=None,
        help="the env needs a GPU: only workers with one take its trials",
    )
    p.add_argument(
        "--no-check",
        action="store_true",
        help="do not step the declared env here before creating the study",
    )


def _pairs(items: list[str] | None, flag: str, example: str) -> list[tuple[str, str]]:
    out = []
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"{flag} {item!r}: use {example}")
        out.append((name, value))
    return out


def _json_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def make_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {k: _json_value(v) for k, v in _pairs(args.env_kwarg, "--env-kwarg", "KEY=VALUE")}


def _component(value: str) -> str | float:
    try:
        return float(value)
    except ValueError:
        return value


def _box(name: str, text: str) -> dict[str, Any]:
    parts = text.split(",")
    scale = parts.pop() if len(parts) == 3 else None
    if len(parts) != 2 or scale not in (None, "log", "linear"):
        raise ValueError(f"--component-box {name}={text!r}: use NAME=MIN,MAX or NAME=MIN,MAX,log")
    try:
        box: dict[str, Any] = {"min": float(parts[0]), "max": float(parts[1])}
    except ValueError:
        raise ValueError(f"--component-box {name}={text!r}: MIN and MAX must be numbers") from None
    return {**box, **({"scale": scale} if scale else {})}


def parse_objective(text: str) -> Any:
    """--task-objective: a name, info:KEY[:REDUCE] or function:pkg.module:function."""
    kind, sep, rest = text.partition(":")
    if not sep:
        return text
    if kind == "function":
        return {"function": rest}
    if kind == "info":
        key, sep, reduce = rest.rpartition(":")
        return {"info": key, "reduce": reduce} if sep else {"info": rest}
    raise ValueError(
        f"--task-objective {text!r}: use return, distance, height, info:KEY[:REDUCE] or "
        "function:pkg.module:function"
    )


def env_from_args(args: argparse.Namespace) -> dict[str, Any] | None:
    """The env declaration the flags make (rl/envs.py checks it), or None when none is given
    (then `--task` must be a built-in task)."""
    components: dict[str, Any] = {}
    example = "NAME=INFO_KEY, e.g. ctrl=reward_ctrl"
    for name, value in _pairs(args.component, "--component", example):
        if name in components:
            raise ValueError(f"--component {name!r} is given twice: component names must differ")
        components[name] = _component(value)
    for name, text in _pairs(args.component_box, "--component-box", "NAME=MIN,MAX[,log]"):
        if name not in components:
            raise ValueError(f"--component-box {name!r}: no --component {name}=... to box")
        value = components[name]
        base = {"constant": value} if isinstance(value, float) else {"key": value}
        components[name] = {**base, **_box(name, text)}
    declared = {
        "packages": args.gym_package,
        "kwargs": make_kwargs(args) if args.env_kwarg else None,
        "complete": args.complete,
        "objective": None if args.task_objective is None else parse_objective(args.task_objective),
        "gpu": args.env_gpu,
    }
    given = {k: v for k, v in declared.items() if v is not None}
    if not components:
        if given:
            flags = ", ".join(f"--{k.replace('_', '-')}" for k in given)
            raise ValueError(f"{flags} declare an env: give its reward terms with --component")
        return None
    return {"components": components, **given}


def check_declared(task: Any, *, skip: bool) -> None:
    """Step a declared task here, as a worker would, when this machine can: what the worker
    would refuse is refused now. Skipped (with a note) where gymnasium or the env's packages
    are not installed: the workers have them, perhaps."""
    if skip or task.builtin:
        return
    _quiet()
    try:
        import gymnasium  # noqa: F401

        from autorl.rl.probe import verify
        from autorl.rl.rewards import import_packages
    except ImportError:
        _note(f"{task.env_id} is not checked here (no gymnasium); the workers will")
        return
    try:
        import_packages(task)
    except ValueError as exc:
        _note(f"{task.env_id} is not checked here ({exc}); the workers will")
        return
    verify(task)


def _note(text: str) -> None:
    print(f"autorl: note: {text}", file=sys.stderr)


def _quiet() -> None:
    # MuJoCo's renderer loads PyOpenGL, whose INFO line says nothing a user can act on.
    logging.getLogger("OpenGL").setLevel(logging.WARNING)


def check_cmd(args: argparse.Namespace) -> int:
    _quiet()
    try:
        from autorl.rl.probe import probe
    except ImportError as exc:
        raise ValueError(f"task check steps the env: install autorl[worker] ({exc})") from exc
    if args.steps < 1:
        raise ValueError(f"--steps {args.steps}: must be at least 1")
    found = probe(
        args.env_id, args.gym_package or [], make_kwargs(args), steps=args.steps, seed=args.seed
    )
    if args.json:
        print(json.dumps(found.to_dict(), indent=2))
        return 0
    _print_probe(found)
    return 0


def _print_probe(found: Any) -> None:
    packages = f" (packages {', '.join(found.packages)})" if found.packages else ""
    limit = found.max_episode_steps
    head = Text(found.env_id, style="bold")
    head.append(
        f"{packages}: observations {found.observation_space}, actions {found.action_space}, "
        + (f"episodes of at most {limit} steps" if limit else "no step limit")
    )
    console.print(head)
    console.print(f"{found.steps} random steps, {found.episodes} episodes ended")
    keys = Table(Column("info key", no_wrap=True), "steps", "min", "max", "mean", "at reset")
    for k in found.keys:
        name = f"{k.key} (term)" if k.key in found.terms else k.key
        keys.add_row(
            name,
            str(k.steps),
            f"{k.min:.3g}",
            f"{k.max:.3g}",
            f"{k.mean:.3g}",
            "yes" if k.at_reset else "",
        )
    console.print(keys)
    _print_terms(found)
    stats = Table(
        Column("per episode, over the episodes (not the reward terms)", no_wrap=True),
        "mean",
        "std",
        title="statistics that could be the task objective",
    )
    for s in found.statistics:
        stats.add_row(s.name, f"{s.mean:.4g}", f"{s.std:.4g}")
    console.print(stats)


def _print_terms(found: Any) -> None:
    terms = " + ".join([*found.terms, *([f"{found.constant:g}"] if found.constant else [])])
    if found.exact:
        console.print(
            f"reward = {terms or '0'} on every step (largest residual {found.residual:.2g})"
        )
    else:
        console.print(
            "no set of info keys adds up to the reward on every step"
            + (f"; the reward-like keys leave up to {found.residual:.4g}" if found.terms else "")
            + ": what the components leave out is kept as the residual term (complete = false)"
        )
    for alt in found.alternatives:
        console.print(f"  these add up too: {' + '.join(alt)}")
    for key in found.zero_terms:
        console.print(f"  {key} was 0 on every step here: a term that did not occur?")
    # (The console shows a newline inside a string as \x0a: blank lines are lines of their own.)
    print()
    console.print("Proposed declaration (an experiment file's [env] table):")
    print()
    print(found.env_table())
    print()
    console.print("or as flags of `autorl study create` / `autorl run`:")
    print()
    print(f"--task {found.env_id} {found.cli_flags()}")
    print()
