"""The outbox only ever touches files it wrote, and distinct worker ids never share one (issue 18,
item 10): `--outbox` pointed at a folder with other contents removed `empty-project/`, renamed
`results/trial-7-final.json` to `.rejected`; ids `a/b`, `a:b` and `a_b` shared one folder. An
outbox of the layout before the marker is still delivered. A real server, a real worker."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from autorl.client import Client
from autorl.worker.outbox import Outbox, outbox_dir
from helpers import ROOT, server_process


def _worker(url: str, root: Path, worker_id: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            *(sys.executable, "-m", "autorl.worker.cli", "--server", url),
            *("--worker-id", worker_id, "--outbox", str(root), "--exit-when-idle"),
            *("--poll-max", "1"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )


def test_the_outbox_touches_only_its_own_files(sqlite_url: str, tmp_path: Path) -> None:
    root = tmp_path / "shared"
    (root / "empty-project").mkdir(parents=True)
    (root / "results").mkdir()
    (root / "results" / "trial-7-final.json").write_text("my results, not a worker's")
    (root / "notes.txt").write_text("mine")
    with server_process(sqlite_url) as url, Client(url) as c:
        # A trial leased to a worker of the old layout, whose result waits in its folder.
        study = c.create_study(
            {
                "name": "elsewhere",
                "algorithm": "random",
                "executor": "other",
                "max_trials": 1,
                "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
            }
        )
        work = c.work("old:worker", ["other"])
        assert work is not None
        old = root / "old_worker"  # where the layout before the marker kept 'old:worker'
        old.mkdir()
        (old / ".lock").write_text("pid 12345\n")
        result = {
            "trial_id": work.trial.id,
            "worker_id": "old:worker",
            "metrics": {"fitness": 0.5},
            "infeasible_reason": None,
        }
        (old / f"trial-{work.trial.id}-old_worker.json").write_text(json.dumps(result))

        ran = _worker(url, root, "w")
        assert ran.returncode == 0, ran.stderr[-2000:]
        trial = c.get_trial(work.trial.id)
        assert trial.state == "completed" and trial.worker_id == "old:worker", trial
        assert study.id == trial.study_id

        # A worker's own folder that holds someone else's files: refused, untouched.
        (root / "taken").mkdir()
        (root / "taken" / "thesis.tex").write_text("mine")
        refused = _worker(url, root, "taken")
    assert refused.returncode == 2 and "holds files that no autorl outbox wrote" in refused.stderr
    assert sorted(p.name for p in (root / "taken").iterdir()) == ["thesis.tex"]
    assert (root / "empty-project").is_dir() and not any((root / "empty-project").iterdir())
    assert [p.name for p in (root / "results").iterdir()] == ["trial-7-final.json"]
    assert (root / "notes.txt").read_text() == "mine"
    assert not old.exists()  # delivered, then removed: it held only the outbox's files
    assert sorted(p.name for p in root.iterdir()) == [
        "empty-project",
        "notes.txt",
        "results",
        "taken",
        "w",
    ]


def test_distinct_worker_ids_never_share_an_outbox(tmp_path: Path) -> None:
    ids = ["a/b", "a:b", "a_b", "a%2Fb", ".", "..", "x" * 200, "x" * 199 + "y"]
    boxes = [Outbox(outbox_dir(tmp_path, w)) for w in ids]  # all open at once: no OutboxInUse
    try:
        assert len({b.dir for b in boxes}) == len(ids)
        assert all(b.dir.parent == tmp_path and not b.dir.name.startswith(".") for b in boxes)
        assert all(len(b.dir.name) <= 120 for b in boxes)
    finally:
        for b in boxes:
            b.close()
