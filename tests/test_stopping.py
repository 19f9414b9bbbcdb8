"""Early stopping: the pure rules, the store's answer on both backends, and a real worker whose
trial the server stops."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from autorl.client import Client
from autorl.client import models as wire
from autorl.rl.studies import EXECUTOR, build_study_spec
from autorl.server.db import Database
from autorl.server.designers.stopping import Curve, StoppingRule, rungs, should_stop
from autorl.server.store import Store
from autorl.server.suggestions import Suggester
from helpers import ROOT, server_process, stop_process

MEDIAN_BEST = StoppingRule(rule="median_best", min_trials=2)
VIZIER = StoppingRule(rule="median", min_trials=2)
ASHA = StoppingRule(rule="asha", min_trials=2, min_step=100, eta=2)


def curve(*values: float, every: int = 100, reached: int | None = None) -> Curve:
    points = [(every * (i + 1), v) for i, v in enumerate(values)]
    return Curve(points, reached if reached is not None else points[-1][0])


# --- the pure rules ---------------------------------------------------------------------------


def test_median_best_stops_a_trial_below_the_median_of_the_others_best() -> None:
    others = [curve(1.0, 2.0), curve(1.5, 2.5), curve(0.5, 3.0)]
    # at step 200 the others' best so far are 2.0, 2.5, 3.0: median 2.5
    assert should_stop(
        MEDIAN_BEST, goal="maximize", step=200, own=[(100, 0.1), (200, 2.4)], others=others
    )
    assert not should_stop(
        MEDIAN_BEST, goal="maximize", step=200, own=[(100, 0.1), (200, 2.5)], others=others
    )
    # its best so far counts, not its last point
    assert not should_stop(
        MEDIAN_BEST, goal="maximize", step=200, own=[(100, 2.6), (200, 0.0)], others=others
    )


def test_median_best_respects_the_goal() -> None:
    others = [curve(1.0), curve(2.0), curve(3.0)]
    assert should_stop(MEDIAN_BEST, goal="minimize", step=100, own=[(100, 2.5)], others=others)
    assert not should_stop(MEDIAN_BEST, goal="minimize", step=100, own=[(100, 0.5)], others=others)
    assert not should_stop(MEDIAN_BEST, goal="maximize", step=100, own=[(100, 2.5)], others=others)


def test_only_trials_that_reached_the_step_count_and_only_their_points_up_to_it() -> None:
    behind = [curve(9.0), curve(9.0)]  # at step 100 only: no value at step 200 yet
    assert not should_stop(MEDIAN_BEST, goal="maximize", step=200, own=[(200, 0.0)], others=behind)
    # reached 300, but judged on the points up to 200
    ahead = [curve(1.0, 1.0, 9.0), curve(1.0, 1.0, 9.0)]
    truncated = [Curve(c.points[:2], 300) for c in ahead]
    for others in (ahead, truncated):
        assert not should_stop(
            MEDIAN_BEST, goal="maximize", step=200, own=[(200, 1.5)], others=others
        )


def test_grace_period_and_min_trials() -> None:
    others = [curve(5.0, 5.0), curve(5.0, 5.0)]
    graced = StoppingRule(rule="median_best", min_trials=2, grace_steps=150)
    assert not should_stop(graced, goal="maximize", step=100, own=[(100, 0.0)], others=others)
    assert should_stop(graced, goal="maximize", step=200, own=[(200, 0.0)], others=others)
    needy = StoppingRule(rule="median_best", min_trials=3)
    assert not should_stop(needy, goal="maximize", step=200, own=[(200, 0.0)], others=others)
    off = StoppingRule(rule="none", min_trials=1)
    assert not should_stop(off, goal="maximize", step=200, own=[(200, 0.0)], others=others)


def test_vizier_median_compares_with_the_running_averages_of_completed_trials() -> None:
    done = [
        Curve([(100, 1.0), (200, 3.0)], 200, True),  # running average at 200: 2.0, best 3.0
        Curve([(100, 2.0), (200, 4.0)], 200, True),  # 3.0, best 4.0
        Curve([(100, 0.0), (200, 2.0)], 200, True),  # 1.0, best 2.0
    ]
    own = [(100, 0.5), (200, 2.5)]
    # median of the running averages 2.0: a best of 2.5 goes on; the bests' median (3.0) stops it
    assert not should_stop(VIZIER, goal="maximize", step=200, own=own, others=done)
    assert should_stop(MEDIAN_BEST, goal="maximize", step=200, own=own, others=done)
    assert should_stop(VIZIER, goal="maximize", step=200, own=[(200, 1.9)], others=done)
    # the goal turns the values: for minimizing, the running averages are -2, -3, -1
    assert should_stop(VIZIER, goal="minimize", step=200, own=[(200, 2.5)], others=done)


def test_vizier_median_counts_no_running_trial() -> None:
    running = [Curve(c.points, c.reached, False) for c in (curve(5.0, 5.0), curve(6.0, 6.0))]
    one_done = [*running, Curve([(100, 5.0), (200, 5.0)], 200, True)]
    own = [(200, 0.0)]
    assert not should_stop(VIZIER, goal="maximize", step=200, own=own, others=running)
    assert not should_stop(VIZIER, goal="maximize", step=200, own=own, others=one_done)  # 1 < 2
    assert should_stop(MEDIAN_BEST, goal="maximize", step=200, own=own, others=running)
    both = [*one_done, Curve([(100, 4.0), (200, 4.0)], 200, True)]
    assert should_stop(VIZIER, goal="maximize", step=200, own=own, others=both)


def test_rungs() -> None:
    assert rungs(100, 3, 1000) == [100, 300, 900]
    assert rungs(100, 2, 99) == []


def test_asha_keeps_the_top_1_over_eta_at_a_rung() -> None:
    others = [curve(1.0), curve(2.0), curve(3.0)]  # with itself 4 trials at rung 100: top 2 go on
    assert not should_stop(ASHA, goal="maximize", step=100, own=[(100, 2.5)], others=others)
    assert should_stop(ASHA, goal="maximize", step=100, own=[(100, 1.5)], others=others)
    assert should_stop(ASHA, goal="minimize", step=100, own=[(100, 2.5)], others=others)


def test_asha_judges_only_the_point_that_crosses_a_rung() -> None:
    others = [curve(1.0, 5.0, 5.0, 5.0), curve(2.0, 5.0, 5.0, 5.0)]
    own = [(100, 3.0), (200, 3.0), (300, 3.0)]
    # 300 is no rung (100, 200, 400): promoted at 200 by then? no, judged at 200 and stopped
    assert should_stop(ASHA, goal="maximize", step=200, own=own[:2], others=others)
    assert not should_stop(ASHA, goal="maximize", step=300, own=own, others=others)
    # a coarse curve crosses rungs 100 and 200 with its first point, at 250
    coarse = [Curve([(250, 5.0)], 250), Curve([(250, 6.0)], 250)]
    assert should_stop(ASHA, goal="maximize", step=250, own=[(250, 1.0)], others=coarse)


@given(
    values=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=6),
    own=st.floats(-1e6, 1e6),
    rule=st.sampled_from([MEDIAN_BEST, VIZIER, ASHA]),
)
def test_the_best_trial_is_never_stopped_and_the_goal_is_symmetric(
    values: list[float], own: float, rule: StoppingRule
) -> None:
    # Completed others (Vizier's rule counts no other): with one point each, a best and a
    # running average are the same value, so the three rules agree on these properties.
    others = [curve(v)._replace(completed=True) for v in values]
    flipped = [curve(-v)._replace(completed=True) for v in values]
    stop = should_stop(rule, goal="maximize", step=100, own=[(100, own)], others=others)
    assert stop == should_stop(rule, goal="minimize", step=100, own=[(100, -own)], others=flipped)
    if own >= max(values):
        assert not stop
    if own < min(values) and len(values) >= rule.min_trials:
        assert stop


def test_the_wire_spec_asks_asha_for_its_first_rung() -> None:
    with pytest.raises(ValidationError, match="needs min_step"):
        wire.EarlyStopping(rule="asha")
    with pytest.raises(ValidationError):
        wire.EarlyStopping(rule="median", grace_steps=-1)
    assert wire.StudySpec(name="s").early_stopping.rule == "none"


# --- the store, on every backend --------------------------------------------------------------


def _study(store: Store, goal: str = "maximize", **rule: object) -> wire.Study:
    return store.create_study(
        wire.StudySpec.model_validate(
            {
                "name": f"es-{goal}",
                "goal": goal,
                "algorithm": "random",
                "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
                "max_trials": 6,
                "parallel_trials": 6,
                "early_stopping": {"min_trials": 2, **rule},
            }
        )
    )


@pytest.mark.parametrize("goal", ["maximize", "minimize"])
def test_a_measurement_below_the_median_of_the_bests_gets_should_stop(
    store: Store, goal: str
) -> None:
    sign = 1.0 if goal == "maximize" else -1.0
    study = _study(store, goal, rule="median_best")
    assert store.get_study(study.id).early_stopping.rule == "median_best"
    a, b, c, d = store.lease(study.id, worker_id="w", count=4, source=Suggester())
    for t, values in ((a, (1.0, 2.0)), (b, (1.5, 2.5))):
        for i, v in enumerate(values):
            lease = store.add_measurement(
                t.id, worker_id="w", step=100 * (i + 1), metrics={"fitness": sign * v}
            )
            assert not lease.should_stop
    # c is compared with a and b at step 100 (best so far 1.0 and 1.5: median 1.25)
    low = store.add_measurement(c.id, worker_id="w", step=100, metrics={"fitness": sign * 0.1})
    assert low.should_stop and low.stop_reason == "early_stopped" and low.lease_expires_at
    high = store.add_measurement(d.id, worker_id="w", step=100, metrics={"fitness": sign * 1.3})
    assert not high.should_stop and high.stop_reason is None
    # a point without the judged metric decides nothing; the heartbeat does not re-judge
    assert not store.add_measurement(
        d.id, worker_id="w", step=200, metrics={"other": 0.0}
    ).should_stop
    assert not store.heartbeat(c.id, worker_id="w").should_stop
    # the stopped trial completes as a normal trial, evaluated where it stopped
    done = store.complete(c.id, worker_id="w", metrics={"fitness": 0.2, "stopped_early": 1.0})
    assert done.state == "completed" and done.value == 0.2


def test_vizier_median_on_the_store_counts_completed_trials_only(store: Store) -> None:
    study = _study(store, rule="median")
    a, b, c, d = store.lease(study.id, worker_id="w", count=4, source=Suggester())
    for t, values in ((a, (1.0, 3.0)), (b, (2.0, 4.0))):  # running averages at 200: 2.0, 3.0
        for i, v in enumerate(values):
            store.add_measurement(t.id, worker_id="w", step=100 * (i + 1), metrics={"fitness": v})
    # a and b are still running: nothing counts yet, however low c is
    low = store.add_measurement(c.id, worker_id="w", step=200, metrics={"fitness": 0.1})
    assert not low.should_stop
    for t in (a, b):
        store.complete(t.id, worker_id="w", metrics={"fitness": 4.0})
    # median of the completed running averages 2.5: 2.4 stops, 2.6 goes on
    assert (
        store.add_measurement(d.id, worker_id="w", step=200, metrics={"fitness": 2.6}).should_stop
        is False
    )
    assert store.add_measurement(
        c.id, worker_id="w", step=200, metrics={"fitness": 2.4}
    ).should_stop


def test_asha_on_the_store_and_the_study_stop_says_why(store: Store) -> None:
    study = _study(store, rule="asha", min_step=100, eta=2)
    a, b, c = store.lease(study.id, worker_id="w", count=3, source=Suggester())
    store.add_measurement(a.id, worker_id="w", step=100, metrics={"fitness": 3.0})
    store.add_measurement(b.id, worker_id="w", step=100, metrics={"fitness": 2.0})
    assert store.add_measurement(
        c.id, worker_id="w", step=100, metrics={"fitness": 1.0}
    ).should_stop
    store.stop_study(study.id)
    lease = store.heartbeat(a.id, worker_id="w")
    assert lease.should_stop and lease.stop_reason == "study_stopped"


def test_a_bad_rule_is_refused_and_nothing_stored(sqlite_url: str) -> None:
    with server_process(sqlite_url) as url, httpx.Client(base_url=url) as http:
        r = http.post(
            "/api/v1/studies",
            json={"name": "bad", "early_stopping": {"rule": "asha", "eta": 3}},
        )
        assert r.status_code == 422 and "min_step" in str(r.json()["detail"])
        assert r.json()["code"]
        r = http.post("/api/v1/studies", json={"name": "bad", "early_stopping": {"rule": "x"}})
        assert r.status_code == 422
        assert http.get("/api/v1/studies").json()["total"] == 0


def test_a_database_from_before_early_stopping_reads_as_none(tmp_path: Path) -> None:
    """0003 adds the column as NULL for the studies that exist."""
    from sqlalchemy import text

    from autorl.server.db import upgrade

    db = Database(f"sqlite:///{tmp_path / 'old.db'}")
    upgrade(db, "0001")
    with db.engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO studies (name, state, goal, metric, algorithm, parameters, max_trials,"
                " parallel_trials, seed, config, created_at, updated_at) VALUES ('old', 'running',"
                " 'maximize', 'fitness', 'random', '[]', 1, 1, 0, '{}', '2026-01-01', '2026-01-01')"
            )
        )
    upgrade(db)
    store = Store(db)
    (old,) = store.list_studies().studies
    assert old.early_stopping.rule == "none"
    db.dispose()


# --- a real worker ----------------------------------------------------------------------------


@pytest.mark.slow
def test_a_worker_trial_stopped_early_completes_with_stopped_early(
    sqlite_url: str, tmp_path: Path
) -> None:
    """A reference trial's curve (posted by hand) is far above anything 500 steps of PPO reach:
    the median rule stops the real trial at its first point, and it completes normally."""
    budget = 100_000
    spec, _ = build_study_spec(
        task="Hopper-v5",
        algorithm="ppo",
        search="none",
        objective="task",
        train_steps=budget,
        eval_episodes=2,
        eval_interval=500,
        trials=2,
        parallel=1,
        early_stopping="median",
    )
    spec["early_stopping"].update(grace_steps=0, min_trials=1)
    with server_process(sqlite_url) as url, Client(url) as c:
        study = c.create_study(spec)
        assert study.early_stopping.rule == "median"
        ref = c.work("reference", [EXECUTOR])
        assert ref is not None
        for step in range(500, budget + 1, 500):
            lease = c.add_measurement(ref.trial.id, "reference", step, {"fitness": 1e6})
            assert not lease.should_stop
        c.complete(ref.trial.id, "reference", {"fitness": 1e6, "stopped_early": 0.0})
        log = open(tmp_path / "worker.log", "w")  # noqa: SIM115 - closed with the process
        cmd = [sys.executable, "-m", "autorl.worker.cli", "--server", url]
        cmd += ["--worker-id", "w", "--outbox", str(tmp_path / "outbox"), "--device", "cpu"]
        cmd += ["--exit-when-idle", "--poll-max", "1"]
        worker = subprocess.Popen(
            cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            assert worker.wait(timeout=300) == 0
        finally:
            stop_process(worker)
            log.close()
        trial = next(t for t in c.all_trials(study.id) if t.id != ref.trial.id)
        assert trial.state == "completed" and trial.metrics is not None
        assert trial.metrics["stopped_early"] == 1.0 and "study_stopped" not in trial.metrics
        assert 500 <= trial.metrics["train_steps"] < budget
        assert trial.value == trial.metrics["fitness"] and trial.has_artifact
        assert c.get_study(study.id).state == "completed"


# --- the study definitions and the flags ------------------------------------------------------


def test_study_definitions_carry_the_rule_sized_to_the_budget() -> None:
    from autorl.experiments.experiment import QUICK
    from autorl.rl.tasks import InvalidConfig

    kw: dict = dict(
        task="Hopper-v5", algorithm="ppo", search="reward", objective="task", eval_episodes=2
    )
    spec, _ = build_study_spec(**kw, train_steps=9000, trials=4, parallel=2, early_stopping="asha")
    assert wire.StudySpec.model_validate(spec).early_stopping.min_step == 1000
    plain, _ = build_study_spec(**kw, train_steps=9000, trials=4, parallel=2)
    assert "early_stopping" not in plain  # a server from before the option takes it
    with pytest.raises(InvalidConfig, match="eval_interval"):
        build_study_spec(
            **kw, train_steps=9000, trials=4, parallel=2, eval_interval=0, early_stopping="median"
        )
    stopping = QUICK.with_overrides(early_stopping="median")
    assert stopping.arm_spec("autorl")[0]["early_stopping"]["rule"] == "median"
    assert stopping.arm_spec("hp")[0]["early_stopping"]["rule"] == "median"
    assert "early_stopping" not in stopping.arm_spec("ht")[0]  # HT's seeds run to the end
    assert "early_stopping" not in QUICK.definition()  # old runs resume as the same experiment
    assert stopping.digest() != QUICK.digest()


def test_the_cli_flags(tmp_path: Path) -> None:
    from autorl.cli.experiment_cmds import experiment_from_args
    from autorl.cli.main import build_parser

    run = build_parser().parse_args(["run", "--early-stopping", "asha"])
    assert experiment_from_args(run).early_stopping == "asha"
    create = build_parser().parse_args(["study", "create", "--early-stopping", "median"])
    assert create.early_stopping == "median"
    toml = tmp_path / "e.toml"
    toml.write_text('[search]\nearly_stopping = "median"\n')
    run = build_parser().parse_args(["run", str(toml)])
    assert experiment_from_args(run).early_stopping == "median"


# --- the report, the plots ------------------------------------------------------------------


def test_the_report_counts_stopped_trials_and_the_compute_saved(
    sqlite_url: str, tmp_path: Path
) -> None:
    from autorl.experiments.plots import write_plots
    from autorl.experiments.report import build_report, compute_lines, fetch_study

    spec, _ = build_study_spec(
        task="Hopper-v5",
        algorithm="ppo",
        search="reward",
        objective="task",
        train_steps=1000,
        eval_episodes=2,
        trials=3,
        parallel=3,
        early_stopping="median",
        name="r-autorl",
    )
    # trial 0 ran to the end; 1 was stopped at 250 steps; 2 at 500 yet scored best
    outcomes = [(1000, 1.0, 0.0), (250, 0.5, 1.0), (500, 2.0, 1.0)]
    with server_process(sqlite_url) as url, Client(url) as c:
        study = c.create_study(spec)
        for steps, fitness, stopped in outcomes:
            work = c.work("w", [EXECUTOR])
            assert work is not None
            c.add_measurement(work.trial.id, "w", steps, {"fitness": fitness})
            metrics = {"fitness": fitness, "train_steps": steps, "stopped_early": stopped}
            c.complete(work.trial.id, "w", metrics)
        data = fetch_study(c, study, "autorl")
    report = build_report({"autorl": data}, name="r")
    arm = report["arms"]["autorl"]
    assert arm["early_stopping"] == "median" and arm["best"]["stopped_early"]
    assert report["compute"] == {
        "train_steps_used": 1750,
        "train_steps_budget": 3000,
        "stopped_early": 2,
        "train_steps_saved": 1250,  # against the 1000 steps the full trial trained
        "saved_fraction": pytest.approx(1250 / 3000),
        "saved_fraction_of_budget": pytest.approx(1250 / 3000),
        "saved_fraction_stopping_arms": pytest.approx(1250 / 3000),
        "reused": 0,
        "train_steps_reused": 0,
        "rules": {"autorl": "median"},
    }
    lines = compute_lines(report)
    assert "stopped early at 500 of 1000 steps" in lines[0]
    assert "41.7% of what the trials would have used" in lines[-1]
    written = write_plots({"autorl": data}, tmp_path / "plots")
    assert all(p.stat().st_size > 0 for p in written)
