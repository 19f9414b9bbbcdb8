"""Numbers and durations as the CLI, the experiment runner and the worker's logs show them."""

from __future__ import annotations

import pytest

from autorl.client import formatting as fmt


@pytest.mark.parametrize(
    ("value", "digits", "text"),
    [
        (None, 4, "-"),
        (float("nan"), 4, "-"),
        (float("inf"), 4, "-"),
        (1234.5678, 4, "1235"),
        (0.000123456, 3, "0.000123"),
        (1234.5678, 6, "1234.57"),
        (3, 4, "3"),  # an int parameter stays exact
        (True, 4, "True"),
        ("relu", 4, "relu"),
    ],
)
def test_number(value: object, digits: int, text: str) -> None:
    assert fmt.number(value, digits) == text


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        (None, "-"),
        (float("inf"), "?"),
        (-3.0, "0s"),
        (0.4, "0s"),
        (59.4, "59s"),
        (59.6, "1m00s"),
        (185, "3m05s"),
        (3599.6, "1h00m"),
        (7620, "2h07m"),
        (90_000, "25h00m"),
    ],
)
def test_duration(seconds: float | None, text: str) -> None:
    assert fmt.duration(seconds) == text


def test_metrics_picks_and_orders_the_keys_given() -> None:
    values = {"steps": 1000.0, "fitness": 12.3456, "other": 1.0}
    assert fmt.metrics(values, ("fitness", "absent", "steps")) == "fitness=12.35 steps=1000"
    assert fmt.metrics(values) == "steps=1000 fitness=12.35 other=1"
    assert fmt.metrics({}, ("fitness",)) == ""
