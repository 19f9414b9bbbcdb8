"""Experiment trackers a trial can also be written to: TensorBoard, MLflow, Weights & Biases.

One small interface, `Tracker`, with one implementation per kind; which ones a trial uses comes
from its study (`config["trackers"]`) and from the worker (`autorl-worker --tracker`). Each run is
named `<study>-trial-<number>` (`-a<attempt>` from the second attempt on) and tagged with the
study, the trial, theta and the hyperparameters, so it can be found from the tracker's side.

A tracker never fails a trial: each call runs on a thread of its own (the training thread only
queues it), and the first error of a tracker is logged once and ends that tracker for the
trial. Each library is imported only when a trial asks for it (the `tensorboard`, `mlflow` and
`wandb` extras).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from autorl.rl.spec import TrackerConfig

log = logging.getLogger("autorl.worker.trackers")

__all__ = ["KINDS", "RunInfo", "Tracker", "Trackers", "make_tracker", "parse_tracker"]


@dataclass(frozen=True)
class RunInfo:
    """What names and tags a trial's run in every tracker."""

    study: str
    study_id: int
    trial_id: int
    trial_number: int
    attempt: int
    worker_id: str
    algorithm: str
    task: str
    search: str
    weights: Mapping[str, float] = field(default_factory=dict)  # theta
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)  # as trained with

    @property
    def name(self) -> str:
        suffix = f"-a{self.attempt}" if self.attempt > 1 else ""
        return f"{self.study}-trial-{self.trial_number}{suffix}"

    def tags(self) -> dict[str, str]:
        return {
            "autorl.study": self.study,
            "autorl.study_id": str(self.study_id),
            "autorl.trial_id": str(self.trial_id),
            "autorl.trial_number": str(self.trial_number),
            "autorl.attempt": str(self.attempt),
            "autorl.worker": self.worker_id,
            "autorl.algorithm": self.algorithm,
            "autorl.task": self.task,
            "autorl.search": self.search,
        }

    def params(self) -> dict[str, Any]:
        """theta as `theta.<component>`, hyperparameters as `hp.<name>` (lists as JSON)."""
        out: dict[str, Any] = {f"theta.{k}": v for k, v in self.weights.items()}
        for k, v in self.hyperparameters.items():
            out[f"hp.{k}"] = json.dumps(v) if isinstance(v, (list, dict)) else v
        return out


class Tracker(Protocol):
    """One kind of tracker, for one trial. Calls come in this order, all from one thread."""

    def start(self, run: RunInfo) -> None:
        """Open the run: name, tags, parameters."""
        ...

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        """A learning-curve point."""
        ...

    def finish(self, metrics: Mapping[str, float] | None, reason: str | None) -> None:
        """Close the run: the final metrics, or why the trial is infeasible (`reason`)."""
        ...


class TensorBoardTracker:
    """Event files under DIR/<run name>: SB3's own logger (train/ losses, time/fps: see
    `sb3_outputs`), the learning curve as eval/*, the final metrics as final/*, and the run's
    tags and parameters as text."""

    def __init__(self, directory: str | None) -> None:
        self.root = Path(directory or "runs")
        self._output: Any = None

    def sb3_outputs(self, run: RunInfo) -> list[Any]:
        from stable_baselines3.common.logger import TensorBoardOutputFormat

        self._output = TensorBoardOutputFormat(str(self.root / run.name))
        return [self._output]

    def start(self, run: RunInfo) -> None:
        if self._output is None:  # made by Trackers before training; not when used alone
            self.sb3_outputs(run)
        text = json.dumps({"tags": run.tags(), "params": run.params()}, indent=1, default=str)
        self._output.writer.add_text("autorl/run", f"```\n{text}\n```", 0)

    def _scalars(self, prefix: str, step: int, metrics: Mapping[str, float]) -> None:
        for k, v in metrics.items():
            self._output.writer.add_scalar(f"{prefix}/{k}", v, step)
        self._output.writer.flush()

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        self._scalars("eval", step, metrics)

    def finish(self, metrics: Mapping[str, float] | None, reason: str | None) -> None:
        if metrics is not None:
            self._scalars("final", int(metrics.get("train_steps", 0)), metrics)
        else:
            self._output.writer.add_text("autorl/infeasible", reason or "", 0)
        self._output.close()


class MLflowTracker:
    """A run in the experiment named for the study, in the tracking store `target` (a tracking
    URI or a local folder; default MLFLOW_TRACKING_URI, else ./mlruns). Infeasible: FAILED."""

    def __init__(self, target: str | None) -> None:
        from mlflow.tracking import MlflowClient

        uri = target or os.environ.get("MLFLOW_TRACKING_URI") or "mlruns"
        if "://" not in uri and not uri.startswith("file:"):
            uri = Path(uri).resolve().as_uri()
        if uri.startswith("file:"):
            # MLflow 3 keeps the file store ("maintenance mode") behind this switch; a local
            # mlruns/ folder is what this tracker is for when no server is named.
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        self.client = MlflowClient(tracking_uri=uri)
        self.run_id = ""

    def start(self, run: RunInfo) -> None:
        from mlflow.entities import Param

        found = self.client.get_experiment_by_name(run.study)
        experiment = found.experiment_id if found else self.client.create_experiment(run.study)
        self.run_id = self.client.create_run(
            experiment, run_name=run.name, tags=run.tags()
        ).info.run_id
        params = [Param(k, str(v)) for k, v in run.params().items()]
        for i in range(0, len(params), 100):  # MLflow takes at most 100 per batch
            self.client.log_batch(self.run_id, params=params[i : i + 100])

    def _metrics(self, step: int, metrics: Mapping[str, float], prefix: str = "") -> None:
        from mlflow.entities import Metric

        stamp = _millis()
        batch = [Metric(prefix + k, float(v), stamp, step) for k, v in metrics.items()]
        self.client.log_batch(self.run_id, metrics=batch)

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        self._metrics(step, metrics, "eval/")

    def finish(self, metrics: Mapping[str, float] | None, reason: str | None) -> None:
        if metrics is not None:
            self._metrics(int(metrics.get("train_steps", 0)), metrics)
            self.client.set_terminated(self.run_id, status="FINISHED")
            return
        self.client.set_tag(self.run_id, "autorl.infeasible_reason", (reason or "")[:5000])
        self.client.set_terminated(self.run_id, status="FAILED")


class WandbTracker:
    """A W&B run in project `target` (default: the study's name), grouped by study. WANDB_MODE
    and the other WANDB_* variables apply as W&B documents them: WANDB_MODE=offline writes the
    run under ./wandb (or WANDB_DIR) with no network, for `wandb sync` later."""

    def __init__(self, target: str | None) -> None:
        import wandb

        self.wandb = wandb
        self.project = target
        self.run: Any = None

    def start(self, run: RunInfo) -> None:
        self.run = self.wandb.init(
            project=self.project or run.study,
            name=run.name,
            group=run.study,
            tags=[f"{k}={v}" for k, v in run.tags().items()][:64],
            config={**run.tags(), **run.params()},
            reinit="create_new",
        )

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        self.run.log({f"eval/{k}": v for k, v in metrics.items()}, step=step)

    def finish(self, metrics: Mapping[str, float] | None, reason: str | None) -> None:
        if metrics is not None:
            self.run.summary.update(dict(metrics))
        else:
            self.run.summary["autorl.infeasible_reason"] = reason or ""
        self.run.finish(exit_code=0 if metrics is not None else 1)


KINDS: dict[str, Callable[[str | None], Tracker]] = {
    "tensorboard": TensorBoardTracker,
    "mlflow": MLflowTracker,
    "wandb": WandbTracker,
}


def parse_tracker(text: str) -> TrackerConfig:
    """`KIND[:TARGET]` from the command line, e.g. `tensorboard:runs/tb`, `mlflow`,
    `mlflow:http://mlflow:5000`, `wandb:my-project`."""
    kind, sep, target = text.partition(":")
    return TrackerConfig.model_validate({"kind": kind, "target": target if sep else None})


def make_tracker(config: TrackerConfig) -> Tracker:
    return KINDS[config.kind](config.target)


_STOP = object()


class Trackers:
    """The trackers of one trial, behind one thread: every call is queued and returns at once;
    a tracker whose call raises is logged once and dropped."""

    def __init__(self, configs: Sequence[TrackerConfig], run: RunInfo) -> None:
        self.run = run
        self._live: list[tuple[str, Tracker]] = []
        for config in _unique(configs):
            try:
                self._live.append((config.kind, make_tracker(config)))
            except Exception as exc:  # not installed, a bad target: the trial goes on
                self._failed(config.kind, "set up", exc)
        # SB3 logger outputs of the trackers that have them (TensorBoard): made here, before
        # the trackers' thread starts; SB3 writes them from the training thread.
        self.sb3_outputs = self._sb3_outputs()
        self._calls: queue.Queue[Any] = queue.Queue()
        self._thread = threading.Thread(target=self._serve, name="trackers", daemon=True)
        self._thread.start()
        self._call("start", run)

    def __bool__(self) -> bool:
        return bool(self._live)

    def _sb3_outputs(self) -> list[Any]:
        out: list[Any] = []
        for kind, tracker in list(self._live):
            make = getattr(tracker, "sb3_outputs", None)
            if make is None:
                continue
            try:
                out += make(self.run)
            except Exception as exc:
                self._failed(kind, "set up", exc)
                self._live.remove((kind, tracker))
        return out

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        self._call("log", step, dict(metrics))

    def finish(
        self,
        metrics: Mapping[str, float] | None = None,
        reason: str | None = None,
        *,
        timeout: float = 60.0,
    ) -> None:
        """Close every run, waiting up to `timeout` seconds for the queued calls."""
        self._call("finish", None if metrics is None else dict(metrics), reason)
        self._calls.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning(
                "trackers of %s still busy after %.0fs; left behind", self.run.name, timeout
            )

    def _call(self, method: str, *args: Any) -> None:
        self._calls.put((method, args))

    def _serve(self) -> None:
        while (item := self._calls.get()) is not _STOP:
            method, args = item
            for kind, tracker in list(self._live):
                try:
                    getattr(tracker, method)(*args)
                except Exception as exc:
                    self._failed(kind, method, exc)
                    self._live.remove((kind, tracker))

    def _failed(self, kind: str, what: str, exc: Exception) -> None:
        log.warning(
            "tracker %s failed to %s for %s (%s: %s); the trial goes on without it",
            kind,
            what,
            self.run.name,
            type(exc).__name__,
            exc,
        )


def _unique(configs: Sequence[TrackerConfig]) -> list[TrackerConfig]:
    seen: dict[tuple[str, str | None], TrackerConfig] = {}
    for c in configs:
        seen.setdefault((c.kind, c.target), c)
    return list(seen.values())


def _millis() -> int:
    import time

    return int(time.time() * 1000)
