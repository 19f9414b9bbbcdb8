"""Real services for the tests: a PostgreSQL cluster and `autorl server` processes on free ports.

The helpers themselves live in the package (autorl.server.process, autorl.server.testing), where
`autorl run` and the benches use the same ones; this module names them for the tests.
"""

from __future__ import annotations

from pathlib import Path

from autorl.server.process import free_port, server_process, stop_process, wait_http
from autorl.server.testing import PostgresCluster

__all__ = ["ROOT", "PostgresCluster", "free_port", "server_process", "stop_process", "wait_http"]

ROOT = Path(__file__).resolve().parents[1]
