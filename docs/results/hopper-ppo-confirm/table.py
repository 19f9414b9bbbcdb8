"""The results tables of this page, in Markdown, from the committed report.json (every figure
in the README's results is printed here, so anyone can recompute them). `autorl confirm` wrote
the report (experiments/confirm_report.py: t intervals, Wilson intervals, BCa bootstrap,
permutation and Fisher tests, detectable effects). Run:
`.venv/bin/python docs/results/hopper-ppo-confirm/table.py`."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
HT = "ht"


def _rate(r: dict[str, Any]) -> str:
    return f"{r['k']}/{r['n']} = {r['rate']:.0%} [{r['low']:.0%}, {r['high']:.0%}]"


def _per_configuration(report: dict[str, Any]) -> list[str]:
    rows = [
        "| configuration | search fitness | seeds | mean ± 95% t | median | sd | min to max "
        f"| hop rate (> {report['threshold']:g} m) [Wilson 95%] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, row in report["configurations"].items():
        f = row["fitness"]
        # the search's fitness of the configuration, from the source the report names
        found = re.search(r"fitness ([-+0-9.e]+)\)", row.get("source", ""))
        search = float(found.group(1)) if found else None
        rows.append(
            f"| `{label}` | {'-' if search is None else f'{search:.2f}'} "
            f"| {row['completed']}/{row['trials']} | {f['mean']:.2f} ± {f['ci']:.2f} "
            f"| {f['median']:.2f} | {f['std']:.2f} | {f['min']:.2f} to {f['max']:.2f} "
            f"| {_rate(row['above_threshold'])} |"
        )
    return rows


def _against_the_pool(report: dict[str, Any]) -> list[str]:
    rows = [
        "| configuration - HT | mean diff [95% BCa] | permutation p | median diff "
        "| detectable at 80% | hop-rate diff | Fisher p |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, row in report["configurations"].items():
        d = row.get("minus_ht")
        if label == HT or not d:
            continue
        rows.append(
            f"| `{label}` | {d['diff']:+.2f} [{d['ci_low']:+.2f}, {d['ci_high']:+.2f}] "
            f"| {d['p']:.3g} | {d['median_diff']:+.2f} | {d['detectable']:.2f} "
            f"| {d['rate_diff']:+.0%} | {d['rate_p']:.3g} |"
        )
    return rows


def _secondary(report: dict[str, Any]) -> list[str]:
    rows = [
        "| configuration | standard return, mean ± 95% t | episode length, mean ± 95% t |",
        "|---|---|---|",
    ]
    for label, row in report["configurations"].items():
        r, n = row["standard_return"], row["episode_length"]
        rows.append(
            f"| `{label}` | {r['mean']:.0f} ± {r['ci']:.0f} | {n['mean']:.0f} ± {n['ci']:.0f} |"
        )
    return rows


def main() -> None:
    report = json.loads((HERE / "report.json").read_text())
    for block in (_per_configuration(report), _against_the_pool(report), _secondary(report)):
        print("\n".join(block), end="\n\n")


if __name__ == "__main__":
    main()
