"""`autorl confirm`: re-train given configurations on many fresh seeds, next to a hand-tuned pool.

A search's winner is partly a lucky training seed (issue 21): the question "is this reward
weighting better than the hand-tuned one?" is answered by training the configuration again on
seeds that no search used, many of them, beside the hand-tuned agent on as many seeds. A
confirmation is that, and nothing else: no search, no early stopping (every seed trains the full
budget: a stopping rule would cut the lagging seeds of one side only).

Each configuration is one study `<name>-<label>` holding `seeds` trials of the same parameters,
and the hand-tuned pool is the study `<name>-ht` with `ht_seeds` trials. All studies share the
study seed, so trial n of every study trains with `trial_seed(seed, n)` and every policy is scored
on the same evaluation episodes (`eval_seed(seed)`). The trials are created with their study in
one request (`StudySpec.trials`), so no designer ever picks one.

The file format (TOML):

    name = "hopper-ppo-confirm"
    task = "Hopper-v5"
    algorithm = "ppo"
    objective = "task"
    seed = 7                  # the study seed of every study (fresh: no earlier run used it)
    train_steps = 150000
    eval_episodes = 5
    seeds = 40                # fresh training seeds per configuration
    ht_seeds = 40             # the hand-tuned pool
    threshold = 5.0           # optional: the rate of seeds above it is reported ("hops")

    [hyperparameters]         # fixed for every study, as in an experiment file
    preset = "default"

    [[configuration]]
    label = "autorl-s1"
    from_report = "../hopper-ppo-laptop/s1/report.json"   # its arm's best trial's parameters,
    arm = "autorl"                                        # relative to this file

    [[configuration]]
    label = "mine"
    reward = { achievement = 1.5, cost = 2.0, survival = 0.5 }   # or hyperparameters = {...}

Running it again resumes: the studies are found by name (their definitions must match) and only
the trials not yet finished are trained. `--max-trials K` trains at most K more trials and stops
cleanly (a chunk of a long run), so a run can be split over sessions and its SQLite database
committed after each chunk.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from rich.console import Console

from autorl.client import Client
from autorl.client.models import Study
from autorl.rl.algorithms import hand_tuned_hyperparameters, hyperparameter_space
from autorl.rl.hyperparameters import Int, Number, PositiveInt
from autorl.rl.spec import (
    AlgorithmName,
    FixedHyperparameters,
    PresetName,
    TaskName,
    error_lines,
)
from autorl.rl.studies import build_study_spec, check_parameters, validate_config

from .experiment import ExperimentError, read_toml
from .launchers import WorkerSpec
from .processes import LocalServer, ProcessError, WorkerPool, running_server_url
from .runner import RunOptions, release_orphans, watch

log = logging.getLogger("autorl.experiments")

__all__ = [
    "HT_LABEL",
    "Configuration",
    "ConfirmOptions",
    "Confirmation",
    "ensure_confirm_studies",
    "load_confirmation",
    "run_confirm",
]

HT_LABEL = "ht"
CONFIRM_FILE = "confirmation.json"
_LABEL = re.compile(r"^[a-z0-9][a-z0-9._-]{0,60}$")


class Configuration(BaseModel):
    """One configuration to confirm: reward multipliers or hyperparameters (exactly one)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    label: str
    source: str = ""  # where it came from, for the reader
    reward: dict[str, Number] | None = None
    hyperparameters: dict[str, Any] | None = None

    @field_validator("label")
    @classmethod
    def _label(cls, value: str) -> str:
        if not _LABEL.match(value) or value == HT_LABEL:
            raise ValueError(
                f"label {value!r} must be lower-case letters, digits, '.', '_' or '-', and not "
                f"{HT_LABEL!r} (the hand-tuned pool's)"
            )
        return value

    @model_validator(mode="after")
    def _one_kind(self) -> Configuration:
        if (self.reward is None) == (self.hyperparameters is None):
            raise ValueError("give exactly one of reward = {...} or hyperparameters = {...}")
        return self

    @property
    def search(self) -> str:
        return "reward" if self.reward is not None else "hyperparameters"

    @property
    def parameters(self) -> dict[str, Any]:
        return dict(self.reward if self.reward is not None else self.hyperparameters or {})


class Confirmation(BaseModel):
    """A confirmation run (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    task: TaskName
    algorithm: AlgorithmName = "ppo"
    objective: Literal["task", "standard"] = "task"
    seed: Annotated[Int, Field(ge=0)]
    train_steps: PositiveInt
    eval_episodes: PositiveInt = 5
    seeds: PositiveInt
    ht_seeds: PositiveInt
    threshold: Number | None = None
    preset: PresetName = "default"
    hyperparameters: FixedHyperparameters = Field(default_factory=dict)
    configurations: Annotated[list[Configuration], Field(min_length=1)]

    @field_validator("name")
    @classmethod
    def _name(cls, value: str) -> str:
        if not _LABEL.match(value):
            raise ValueError(f"name {value!r} must be lower-case letters, digits, '.', '_', '-'")
        return value

    @model_validator(mode="after")
    def _specs(self) -> Confirmation:
        labels = [c.label for c in self.configurations]
        dupes = sorted({x for x in labels if labels.count(x) > 1})
        if dupes:
            raise ValueError(f"configuration labels must differ; repeated: {dupes}")
        for label in [HT_LABEL, *labels]:  # the worker's own checks, before any server
            self.study_spec(label)
        return self

    def configuration(self, label: str) -> Configuration | None:
        return next((c for c in self.configurations if c.label == label), None)

    @property
    def labels(self) -> list[str]:
        return [HT_LABEL, *(c.label for c in self.configurations)]

    def study_name(self, label: str) -> str:
        return f"{self.name}-{label}"

    def study_spec(self, label: str) -> dict[str, Any]:
        """The wire-format study of the pool (`ht`) or of one configuration, its trials
        included: every trial the same parameters, trial n trained with trial_seed(seed, n)."""
        conf = self.configuration(label)
        search = "none" if conf is None else conf.search
        count = self.ht_seeds if conf is None else self.seeds
        fixed = dict(self.hyperparameters)
        params = {} if conf is None else conf.parameters
        if search == "hyperparameters":
            # As in an experiment's HP arm: fixed values of searched hyperparameters become the
            # configuration's (its own values win), since a study cannot both fix and search one.
            searched = {p["name"] for p in hyperparameter_space(self.algorithm)}
            params = {**{k: fixed.pop(k) for k in sorted(searched & set(fixed))}, **params}
        spec, _ = build_study_spec(
            task=self.task,
            algorithm=self.algorithm,
            search=search,
            objective=self.objective,
            train_steps=self.train_steps,
            eval_episodes=self.eval_episodes,
            eval_interval=0,  # the final evaluation is the result; curves would cost compute
            trials=count,
            parallel=count,
            seed=self.seed,
            name=self.study_name(label),
            hyperparameters=fixed,
            early_stopping="none",
            preset=self.preset,
            quasi_random_start=True,  # no hand-tuned seed trial: the trials are given below
        )
        if search == "hyperparameters":
            # Only the searched hyperparameters are parameters; the study's space is theirs.
            names = {p["name"] for p in spec["parameters"]}
            unknown = sorted(set(params) - names)
            if unknown:
                raise ValueError(
                    f"configuration {label!r}: {unknown} are not searched hyperparameters "
                    f"({sorted(names)}); fix them in [hyperparameters] instead"
                )
            # A searched hyperparameter the configuration leaves out keeps its hand-tuned value.
            hand = hand_tuned_hyperparameters(self.algorithm, self.preset)
            params = {**{n: hand[n] for n in sorted(names - set(params))}, **params}
        check_parameters(validate_config(spec["config"]), params)  # as the worker will
        spec["algorithm"] = "random"  # no designer is ever asked: every trial is given
        spec["trials"] = [{"parameters": params} for _ in range(count)]
        spec["config"]["experiment"] = {"name": self.name, "arm": label, "phase": "confirm"}
        return spec

    @property
    def total_trials(self) -> int:
        return self.ht_seeds + self.seeds * len(self.configurations)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump()


# --- the file ---------------------------------------------------------------------------------


def _from_trial(entry: dict[str, Any]) -> dict[str, Any]:
    """`trial = ID` with `server = URL`: that trial's parameters, read from the server, as
    reward weights or hyperparameters by its study's search (and the source naming it)."""
    from autorl.client import AutorlClientError

    trial_id, server = entry.pop("trial"), entry.pop("server", None)
    label = entry.get("label")
    if not isinstance(server, str) or not isinstance(trial_id, int) or isinstance(trial_id, bool):
        raise ExperimentError(
            f'configuration {label!r}: trial = ID needs server = "http://HOST:PORT" beside it'
        )
    try:
        with Client(server, retries=1) as client:
            trial = client.get_trial(trial_id)
            study = client.get_study(trial.study_id)
    except AutorlClientError as exc:
        msg = f"configuration {label!r}: trial {trial_id} on {server}: {exc}"
        raise ExperimentError(msg) from None
    search = study.config.get("search")
    if search not in ("reward", "hyperparameters"):
        raise ExperimentError(
            f"configuration {label!r}: trial {trial_id} is of study {study.name!r}, which "
            f"searches {search!r}: only reward and hyperparameter trials are configurations"
        )
    entry["reward" if search == "reward" else "hyperparameters"] = dict(trial.parameters)
    entry.setdefault(
        "source",
        f"{server}: study {study.name!r} trial #{trial.number} (id {trial.id}, fitness "
        f"{trial.value})",
    )
    return entry


def _resolve(entry: Mapping[str, Any], base: Path) -> dict[str, Any]:
    """A [[configuration]] table with `from_report` + `arm` replaced by the parameters of that
    arm's best trial in the report, or `trial` + `server` by that trial's (the source names
    where they came from)."""
    entry = dict(entry)
    if "trial" in entry:
        return _from_trial(entry)
    report_path = entry.pop("from_report", None)
    arm = entry.pop("arm", None)
    if report_path is None:
        if arm is not None:
            raise ExperimentError(f"configuration {entry.get('label')!r}: arm needs from_report")
        return entry
    path = (base / str(report_path)).resolve()
    try:
        report = json.loads(path.read_text())
        best = report["arms"][arm]["best"]
    except FileNotFoundError as exc:
        raise ExperimentError(f"no report {path}") from exc
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ExperimentError(f"{path}: no best trial of arm {arm!r} ({exc})") from exc
    kind = "reward" if arm == "autorl" else "hyperparameters"
    if arm not in ("autorl", "hp"):
        raise ExperimentError(f"configuration {entry.get('label')!r}: arm must be autorl or hp")
    entry[kind] = dict(best["parameters"])
    entry.setdefault(
        "source",
        f"{report_path}: {arm} best trial #{best['number']} (id {best['trial_id']}, "
        f"fitness {best['fitness']:.4g})",
    )
    return entry


def confirmation_from_toml(data: Mapping[str, Any], *, base: Path, name: str) -> Confirmation:
    values = dict(data)
    confs = values.pop("configuration", [])
    if not isinstance(confs, list):
        raise ExperimentError("configuration: use [[configuration]] tables")
    values["configurations"] = [_resolve(c, base) for c in confs if isinstance(c, Mapping)]
    values.setdefault("name", name)
    hp = dict(values.pop("hyperparameters", {}) or {})
    if "preset" in hp:
        values["preset"] = hp.pop("preset")
    values["hyperparameters"] = hp
    return _validated(values)


def _validated(values: Mapping[str, Any]) -> Confirmation:
    try:
        return Confirmation.model_validate(dict(values))
    except ValidationError as exc:
        lines = error_lines(exc, Confirmation)
        text = "; ".join(f"{loc}: {text}" if loc else text for loc, text in lines)
        raise ExperimentError(text) from None
    except ValueError as exc:  # the worker's checks (InvalidConfig) inside a validator
        raise ExperimentError(str(exc)) from None


def load_confirmation(path: str | Path) -> Confirmation:
    path = Path(path)
    data = read_toml(path, "confirmation")
    try:
        return confirmation_from_toml(data, base=path.parent, name=path.stem.lower())
    except ExperimentError as exc:
        raise ExperimentError(f"{path}: {exc}") from exc


# --- the studies ------------------------------------------------------------------------------


def _same_study(study: Study, spec: Mapping[str, Any]) -> list[str]:
    """What differs between a stored study and the spec (the trials are compared by count)."""
    config = {k: v for k, v in spec["config"].items() if k != "experiment"}
    stored = {k: v for k, v in study.config.items() if k != "experiment"}
    diffs = [] if stored == config else ["config"]
    if study.max_trials != spec["max_trials"]:
        diffs.append("seeds")
    if study.seed != spec["seed"]:
        diffs.append("seed")
    params = {p.name for p in study.parameters}
    if params != {p["name"] for p in spec["parameters"]}:
        diffs.append("parameters")
    return diffs


def ensure_confirm_studies(client: Client, conf: Confirmation) -> dict[str, Study]:
    """Find each study of the confirmation by name, or create it with its trials."""
    out: dict[str, Study] = {}
    for label in conf.labels:
        spec = conf.study_spec(label)
        study = client.find_study(spec["name"])
        if study is None:
            study = client.create_study(spec)
        else:
            diffs = _same_study(study, spec)
            wanted = spec["trials"][0]["parameters"]
            first = next(iter(client.iter_trials(study.id)), None)
            if first is not None and first.parameters != wanted:
                diffs.append("parameters")
            if diffs:
                raise ExperimentError(
                    f"study {study.name!r} exists with other settings ({', '.join(diffs)}); "
                    "give the confirmation another name to start afresh"
                )
        out[label] = client.get_study(study.id)
    return out


# --- running ----------------------------------------------------------------------------------


@dataclass
class ConfirmOptions(RunOptions):
    max_trials: int | None = None  # this invocation trains at most this many trials


def _left(studies: Mapping[str, Study]) -> int:
    return sum(
        s.max_trials - sum(s.counts.get(k, 0) for k in ("completed", "infeasible", "failed"))
        for s in studies.values()
    )


def _prepare(conf: Confirmation, run_dir: Path) -> None:
    path = run_dir / CONFIRM_FILE
    if path.exists():
        stored = _validated(json.loads(path.read_text()))
        if stored.model_dump(exclude={"description"}) != conf.model_dump(exclude={"description"}):
            raise ExperimentError(
                f"{run_dir} holds another confirmation ({path}); use another --out"
            )
    run_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(conf.to_dict(), indent=2))


def run_confirm(conf: Confirmation, opts: ConfirmOptions, console: Console) -> int:
    """Train what is left (at most `max_trials` of it) with local workers; then, when nothing
    is left, write the report. Returns 0, or 130 on Ctrl-C."""
    from .confirm_report import confirm_report, print_confirm_report, save_confirm_report

    other = running_server_url(opts.run_dir)
    if other is not None:
        raise ProcessError(f"a run is going on in {opts.run_dir} (its server answers at {other})")
    _prepare(conf, opts.run_dir)
    server = LocalServer(opts.run_dir)
    pool: WorkerPool | None = None
    try:
        url = server.start()
        with Client(url, retries=2) as client:
            studies = ensure_confirm_studies(client, conf)
            release_orphans(client, studies)
            left = _left(studies)
            console.print(
                f"{conf.name}: {conf.total_trials - left} of {conf.total_trials} trials done",
                highlight=False,
            )
            if left and (opts.max_trials is None or opts.max_trials > 0):
                budget = left if opts.max_trials is None else min(left, opts.max_trials)
                workers = max(1, min(opts.workers, budget))
                per_worker = math.ceil(budget / workers) if opts.max_trials is not None else None
                spec = WorkerSpec(url, workers, opts.run_dir, max_trials=per_worker)
                pool = WorkerPool(spec)
                pool.start()
                title = (
                    f"{conf.name}: {len(conf.configurations)} configurations x {conf.seeds} seeds"
                    f" + {conf.ht_seeds} hand-tuned, {conf.train_steps} steps/trial"
                )
                watch(client, studies, console, opts, title=title, pool=pool, server=server)
                pool.stop()
                studies = {k: client.get_study(s.id) for k, s in studies.items()}
                left = _left(studies)
            if left:
                console.print(
                    f"{conf.total_trials - left} of {conf.total_trials} trials done; run the "
                    "same command again to go on",
                    highlight=False,
                )
                return 0
            report, data = confirm_report(client, conf)
            save_confirm_report(report, data, opts.run_dir)
            print_confirm_report(report, console)
        return 0
    except KeyboardInterrupt:
        console.print("\nstopping: the workers give their trials back; run again to resume")
        return 130
    finally:
        if pool is not None:
            pool.stop()
        server.stop()
