"""`autorl study export` and `autorl study import`: a study as a file, to move it to another
server or backend (the format: autorl/client/study_file.py; README "Moving a study")."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from autorl.client import Client
from autorl.client import formatting as fmt


def add_parsers(ssub: Any, client_options: Callable[[argparse.ArgumentParser], None]) -> None:
    p = ssub.add_parser(
        "export", help="write a study, its trials and curves (and policies) to a file"
    )
    p.add_argument("study", help="study id or name")
    p.add_argument("--artifacts", action="store_true", help="include the trials' policies (base64)")
    p.add_argument(
        "-o",
        "--output",
        metavar="FILE",
        default=None,
        help="the file to write (default: standard output); written whole or not at all",
    )
    client_options(p)
    p.set_defaults(func=export_study)
    p = ssub.add_parser("import", help="create a study from a file of `autorl study export`")
    p.add_argument("file", help="the study file")
    p.add_argument("--name", default=None, help="the new study's name instead of the file's")
    client_options(p)
    p.set_defaults(func=import_study)


def export_study(args: argparse.Namespace) -> int:
    from .study_cmds import client_from, study_id

    with client_from(args) as c:
        sid, name = study_id(c, args.study)
        if args.output in (None, "-"):
            c.export_study(sid, sys.stdout.buffer, artifacts=args.artifacts)
            sys.stdout.buffer.flush()
            return 0
        end = _export_to(c, sid, Path(args.output), artifacts=args.artifacts)
    counts = end.model_dump(exclude={"kind"})
    if args.json:
        print(json.dumps({"id": sid, "name": name, "file": args.output, **counts}))
    else:
        print(
            fmt.text(
                f"study {sid} ({name}): {end.trials} trials, {end.measurements} measurements, "
                f"{end.artifacts} artifacts -> {args.output}"
            )
        )
    return 0


def _export_to(c: Client, sid: int, target: Path, *, artifacts: bool) -> Any:
    """Into a file beside `target`, renamed to it once whole: a failed export leaves no file
    that looks like one."""
    part = target.with_name(f".{target.name}.part")
    try:
        with part.open("wb") as f:
            end = c.export_study(sid, f, artifacts=artifacts)
        os.replace(part, target)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise ValueError(f"cannot write {target}: {exc.strerror or exc}") from None
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return end


def import_study(args: argparse.Namespace) -> int:
    from .study_cmds import client_from

    path = Path(args.file)
    if not path.is_file():
        raise ValueError(f"{path}: no such file (give a file of `autorl study export`)")
    with client_from(args) as c:
        try:
            study = c.import_study(path, name=args.name)
        except OSError as exc:
            raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    print(study.model_dump_json(indent=2) if args.json else study.id)
    return 0
