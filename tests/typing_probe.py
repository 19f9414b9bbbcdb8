"""Read by mypy (`mypy tests bench` in scripts/test.sh), never run: names imported across the
package's folders reach mypy with their types, not as Any.

`assert_type` fails when the expression is Any, so each line fails where mypy cannot follow an
import of `autorl.*`, as it could not while the editable install was an import hook and a
global `ignore_missing_imports` made every `autorl.*` name Any. The config's
`disallow_any_unimported` guards the annotations the same way everywhere; these lines also
cover inferred types, which no annotation names.
"""

from __future__ import annotations

from typing import assert_type

from autorl.client import Client
from autorl.client.models import Study
from autorl.experiments.report import find_experiment
from autorl.server.designers.gp_bandit import refit_size
from autorl.worker.loop import Worker


def tests_see_the_server() -> None:
    assert_type(refit_size(40), int)


def the_worker_sees_the_client(worker: Worker) -> None:
    assert_type(worker.client, Client)  # inferred from Worker.__init__'s `client: Client`


def experiments_see_the_client(client: Client) -> None:
    assert_type(find_experiment(client, "x"), tuple[str | None, Study | None])
