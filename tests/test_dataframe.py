"""Client.trials_dataframe against a real server: Optuna's columns, from the public API."""

from __future__ import annotations

import pandas as pd

from autorl.client import Client
from helpers import server_process


def test_trials_dataframe_has_optunas_columns(sqlite_url: str) -> None:
    with server_process(sqlite_url) as url, Client(url) as c:
        study = c.create_study(
            {
                "name": "frame",
                "algorithm": "random",
                "parameters": [
                    {"name": "x", "type": "float", "min": 0, "max": 1},
                    {"name": "kind", "type": "categorical", "values": ["a", "b"]},
                ],
                "max_trials": 5,
                "parallel_trials": 3,
            }
        )
        done, bad, _open = c.suggest(study.id, "me", count=3)
        c.complete(done.id, "me", {"fitness": 0.5, "train_steps": 10.0})
        c.complete(bad.id, "me", infeasible_reason="diverged: nan")
        frame = c.trials_dataframe(study.id)

    assert list(frame.columns[:6]) == [
        "number",
        "value",
        "state",
        "datetime_start",
        "datetime_complete",
        "duration",
    ]
    assert {"params_x", "params_kind", "metrics_fitness", "metrics_train_steps"} <= set(frame)
    assert list(frame["state"]) == ["completed", "infeasible", "active"]
    assert frame["value"].iloc[0] == 0.5 and pd.isna(frame["value"].iloc[1])
    assert frame["params_x"].iloc[0] == done.parameters["x"]
    assert frame["infeasible_reason"].iloc[1] == "diverged: nan"
    assert frame["duration"].iloc[0] >= pd.Timedelta(0) and pd.isna(frame["duration"].iloc[2])
    assert (
        str(frame["datetime_start"].dtype).startswith("datetime64")
        and frame["datetime_start"].dt.tz is not None
    )
