"""The PB2 page's secondary, descriptive comparison (fixed in its README before the runs): per
study seed, the population arm's best fitness here (PB2) minus the PBT page's (PBT), with the
statistics `autorl compare` gives a pair (experiments/stats.py). Also whether the other arms,
run again here with the same seeds, reproduced the PBT page's bests (then the two pages differ
only in the fourth arm). Run: `.venv/bin/python docs/results/hopper-ppo-pb2/pb2_vs_pbt.py`."""

from __future__ import annotations

import json
from pathlib import Path

from autorl.experiments import stats

HERE = Path(__file__).resolve().parent
PBT = HERE.parent / "hopper-ppo-pbt"


def best(page: Path, seed: int) -> dict[str, float]:
    report = json.loads((page / "runs" / f"s{seed}" / "report.json").read_text())
    return {arm: s["best_fitness"] for arm, s in report["arms"].items()}


def main() -> None:
    diffs, same = [], True
    for seed in (0, 1, 2):
        pb2, pbt = best(HERE, seed), best(PBT, seed)
        diffs.append(pb2["pbt"] - pbt["pbt"])
        same &= all(pb2[a] == pbt[a] for a in ("ht", "hp", "autorl"))
        print(f"seed {seed}: PB2 {pb2['pbt']:.3f}  PBT {pbt['pbt']:.3f}  diff {diffs[-1]:+.3f}")
    d = stats.paired(diffs)
    print(
        f"PB2 - PBT over the 3 seeds: {d['mean']:+.2f} ± {d['ci']:.2f} m (95% t), "
        f"{d['wins']}W {d['losses']}L {d['ties']}T, sign-flip p {d['p_permutation']:.2g}, "
        f"detectable {d['detectable']:.1f} m"
    )
    print(f"HT, HP and AutoRL bests identical on both pages, seed by seed: {same}")


if __name__ == "__main__":
    main()
