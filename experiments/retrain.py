"""After the search: each arm's best configuration, and HT, re-trained on the same fresh seeds.

The best of 8 trials against the best of 2 HT seeds favours the arm with more draws (issue 11):
part of a winner's fitness is its lucky seed. So `autorl run` re-trains the configuration each
arm found (AutoRL's best reward weights, HP's best hyperparameters, HT's hand-tuned agent) on
`retrain_seeds` training seeds that no search trial used, the same seeds in every arm, and the
headline comparison is on those.

Each arm's re-training is a study `<experiment>-<arm>-retrain`: the arm's own config (the same
budget, the same evaluation episodes), but the study seed `retrain_seed(seed)`, so that its
trial n trains with `trial_seed(retrain_seed(seed), n)` in every arm (paired by seed), and
`retrain_seeds` trials added with the best trial's parameters (HT: trials with none, as its arm).

The PBT arm is not re-trained: its best policy was trained through a schedule of θ and copies
of other members' networks (its lineage), not with one configuration that fresh seeds could
train again, and its final θ alone is not what made it. Its comparison is the search's own, run
against run (`autorl compare`); re-training its learned schedule on fresh seeds is left open.
"""

from __future__ import annotations

from typing import Any

from autorl.client import Client
from autorl.client.models import Study

from .experiment import BASE_ARMS, Experiment
from .report import ArmData, fetch_study

__all__ = ["RETRAIN_SUFFIX", "ensure_retrain_studies", "fetch_retrain", "retrain_seed"]

RETRAIN_SUFFIX = "-retrain"
# Study seeds are < 2**31; the search's trial seeds hash (seed, number), the re-training's hash
# (seed + this, number): no search trial of this experiment trains with a re-training seed.
_RETRAIN_OFFSET = 1_000_003


def retrain_seed(seed: int) -> int:
    return (seed + _RETRAIN_OFFSET) % (2**31 - 1)


def retrain_spec(experiment: Experiment, arm: str, best: dict[str, Any]) -> dict[str, Any]:
    """The re-training study of one arm, its trials included; `best` is the parameters of the
    arm's best trial.

    Never the arm's early stopping: a stopping rule would cut the lagging seeds of the searched
    arms (HP, AutoRL) and never HT's, whose study has none, so the comparison on the re-trained
    seeds would be biased against the searched arms' slow starters. Every seed trains the full
    budget."""
    spec, _ = experiment.arm_spec(arm)
    spec.pop("early_stopping", None)
    spec["name"] += RETRAIN_SUFFIX
    spec["seed"] = retrain_seed(experiment.seed)
    spec["max_trials"] = experiment.retrain_seeds
    spec["parallel_trials"] = min(experiment.parallel, experiment.retrain_seeds)
    spec["config"]["experiment"] = {"name": experiment.name, "arm": arm, "phase": "retrain"}
    if spec["parameters"]:
        # Given with the study (one request): no designer pick can slip in before them.
        spec["trials"] = [{"parameters": best} for _ in range(experiment.retrain_seeds)]
    return spec


def ensure_retrain_studies(client: Client, experiment: Experiment) -> dict[str, Study]:
    """Find or create each finished arm's re-training study, with its trials. Arms with no
    completed trial are left out; {} when retrain_seeds is 0."""
    if experiment.retrain_seeds < 1:
        return {}
    out: dict[str, Study] = {}
    for arm in BASE_ARMS:  # (not PBT: see the module docstring)
        searched = client.find_study(experiment.study_name(arm))
        if searched is None or searched.best_trial is None or searched.state == "running":
            continue
        best = dict(searched.best_trial.parameters)
        spec = retrain_spec(experiment, arm, best)
        study = client.find_study(spec["name"])
        if study is None:
            study = client.create_study(spec)
        elif spec["parameters"] and study.state == "running":
            # A study made before trials came with it, by an interrupted earlier run.
            have = len(client.all_trials(study.id))
            for _ in range(have, experiment.retrain_seeds):
                client.add_trial(study.id, best)
        out[arm] = client.get_study(study.id)
    return out


def fetch_retrain(client: Client, name: str) -> dict[str, ArmData]:
    """The re-training studies of experiment `name` on the server (none: {})."""
    out = {}
    for arm in BASE_ARMS:
        study = client.find_study(f"{name}-{arm}{RETRAIN_SUFFIX}")
        if study is not None:
            out[arm] = fetch_study(client, study, arm, curves="none")
    return out
