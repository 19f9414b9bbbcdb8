"""Trained policies from the server: the best of a study on disk, and a trial re-evaluated.

Artifacts hold tensors and plain data only (worker/policies.py): loading one runs nothing from
it, whoever uploaded it. meta.json is read within bounds, so this module works without torch;
the SB3 export and the evaluation need the worker extra.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from autorl.client import Client, NotFound
from autorl.client.models import Study, Trial
from autorl.client.population import lineage, schedules
from autorl.worker.artifact import read_policy_meta

log = logging.getLogger(__name__)

__all__ = ["reevaluate", "resolve_trial", "save_best", "save_trial"]

# What `evaluate` compares between the recorded and the new evaluation.
COMPARED = ("fitness", "task_objective_mean", "standard_return_mean", "episode_length_mean")


def best_trial(client: Client, study: Study) -> Trial:
    if study.best_trial is None:
        raise NotFound(404, f"study {study.name!r} has no completed trial yet")
    return client.get_trial(study.best_trial.id)


def resolve_trial(client: Client, ref: str) -> Trial:
    """A trial id, or a study (id prefixed `study:`, or name): its best trial."""
    if ref.isdigit():
        return client.get_trial(int(ref))
    return best_trial(client, client.lookup_study(ref.removeprefix("study:")))


def download_policy(client: Client, trial: Trial) -> bytes:
    if trial.state != "completed":
        raise NotFound(404, f"trial {trial.id} is {trial.state}: it has no trained policy")
    return client.download_artifact(trial.id)


def save_trial(client: Client, trial: Trial, study: Study, out_dir: Path) -> dict[str, Path]:
    """policy.zip (the artifact, `load_policy` reads it), trial.json (the study, the trial's
    parameters, metrics and learning curve), meta.json (what the worker trained with) and,
    where the worker extra is installed, SB3's own model.zip and vecnormalize.pkl, built here
    from the artifact's safe parts (SB3's format: pickles, for SB3's tools)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    blob = download_policy(client, trial)
    meta = read_policy_meta(blob)  # bounded; ArtifactError (a ValueError) for anything else
    paths = {
        "policy": out_dir / "policy.zip",
        "trial": out_dir / "trial.json",
        "meta": out_dir / "meta.json",
    }
    paths["policy"].write_bytes(blob)
    record = {
        "study": {
            "id": study.id,
            "name": study.name,
            "config": study.config,
            "parameters": [p.model_dump(exclude_none=True) for p in study.parameters],
        },
        "trial": trial.model_dump(mode="json"),
    }
    paths["trial"].write_text(json.dumps(record, indent=2))
    paths["meta"].write_text(json.dumps(meta, indent=2, sort_keys=True))
    if study.population.rule != "none":
        paths["schedule"] = out_dir / "schedule.json"
        paths["schedule"].write_text(json.dumps(member_schedule(client, study, trial), indent=2))
    try:
        from autorl.worker.policies import export_sb3
    except ImportError as exc:  # a client-only install
        log.warning("no SB3 model.zip (%s): pip install 'autorl[worker]'", exc)
        return paths
    paths.update(export_sb3(blob, out_dir, study.config, trial.parameters))
    return paths


def member_schedule(client: Client, study: Study, trial: Trial) -> dict[str, Any]:
    """A population member's reward schedule: its own θ over its steps, and the lineage its
    network was trained through (client/population.py), with the study's decision rule."""
    events = client.population_history(study.id).events
    trials = client.all_trials(study.id)
    own = schedules(events, trials).get(trial.number, [])
    chain = lineage(events, trials, trial.id)
    return {
        "study": study.name,
        "trial_id": trial.id,
        "number": trial.number,
        "population": study.population.model_dump(exclude_none=True),
        "schedule": [{"step": step, "parameters": params} for step, params in own],
        "lineage": [seg.to_dict() for seg in chain],
    }


def save_best(client: Client, study: Study, out_dir: Path) -> tuple[Trial, dict[str, Path]]:
    trial = best_trial(client, study)
    return trial, save_trial(client, trial, study, out_dir)


def reevaluate(
    client: Client,
    trial: Trial,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Download the trial's policy and score it again.

    By default on the trial's own evaluation episodes (the study's eval_episodes and evaluation
    seeds): the policy is deterministic, so the numbers must match the recorded ones. Other
    `episodes` or `seed` give a fresh estimate of the same J(pi).
    """
    import torch

    from autorl.worker.evaluation import evaluate, load_policy

    torch.set_num_threads(1)  # as the worker trains and evaluates: the same arithmetic
    study = client.get_study(trial.study_id)
    blob = download_policy(client, trial)
    policy = load_policy(blob, study.config, trial.parameters, device=device)
    fresh = evaluate(policy, study.config, episodes=episodes, seed=seed, device=device)
    recorded = trial.metrics or {}
    same_episodes = (episodes is None or episodes == study.config.get("eval_episodes")) and (
        seed is None
    )
    rows = {
        key: {
            "recorded": recorded.get(key),
            "evaluated": fresh.get(key),
            "difference": None
            if recorded.get(key) is None or fresh.get(key) is None
            else fresh[key] - recorded[key],
        }
        for key in COMPARED
    }
    return {
        "trial_id": trial.id,
        "study": study.name,
        "number": trial.number,
        "episodes": episodes or study.config.get("eval_episodes"),
        "same_episodes": same_episodes,
        "comparison": rows,
        "metrics": fresh,
    }
