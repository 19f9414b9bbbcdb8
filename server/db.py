"""Engines, transactions and migrations: the one place that knows about database drivers.

SQLite is the embedded default: WAL mode so readers never block the writer, a busy timeout so
concurrent writers wait instead of failing, and write transactions that take the lock up front
(BEGIN IMMEDIATE) so two transactions never both read and then both try to upgrade to a write lock
(the "database is locked" failures Optuna users report). PostgreSQL goes through psycopg 3; there
a write transaction locks the rows it changes (SELECT ... FOR UPDATE in the store).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, inspect, make_url, text
from sqlalchemy.exc import ArgumentError, DBAPIError, OperationalError
from sqlalchemy.orm import Session

from .errors import DatabaseURLError, SchemaOutdatedError, UnavailableError

log = logging.getLogger(__name__)

SQLITE_BUSY_TIMEOUT_S = 30.0
BACKENDS = ("sqlite", "postgresql")
_URL_FORMS = "sqlite:///PATH (or a file's path) or postgresql://USER:PASSWORD@HOST/DB"
_PG_MIGRATION_LOCK = 0x6175746F726C  # "autorl": an advisory lock id for concurrent upgrades


def normalize_url(url: str) -> str:
    """Use psycopg 3 for PostgreSQL URLs that name no driver; a bare path is a SQLite file."""
    if "://" not in url:
        return f"sqlite:///{Path(url).resolve()}"
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    return url


def _sqlite_file(path: Path, *, create: bool) -> None:
    if create:
        path.parent.mkdir(parents=True, exist_ok=True)
    elif not path.is_file():
        raise DatabaseURLError(
            f"no SQLite database at {path} (nothing was created): give the file of an existing "
            "one, or make one with `autorl db upgrade --db URL` or by starting `autorl server`"
        )


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Let SQLAlchemy's BEGIN below drive transactions instead of the sqlite3 module.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        write = conn.get_execution_options().get("autorl_write", True)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")


class Database:
    """An engine with one transaction helper: `with db.transaction(write=True) as session:`.

    The helper commits on success, rolls back on any exception, and turns driver errors that a
    retry can cure (locks, lost connections) into UnavailableError, so no driver exception
    crosses into the API layer.
    """

    def __init__(self, url: str, *, pool_size: int = 10, create: bool = True) -> None:
        """`create=False` (a command that only reads): a SQLite file that does not exist is
        DatabaseURLError, and neither it nor its folder is made. Raises DatabaseURLError for a
        URL of another kind of database."""
        self.url = normalize_url(url)
        self.backend = self.url.split(":", 1)[0].split("+", 1)[0]
        try:
            self.safe_url = make_url(self.url).render_as_string(hide_password=True)
        except ArgumentError as exc:
            raise DatabaseURLError(f"cannot read the database URL {url!r}: {exc}") from None
        if self.backend not in BACKENDS:
            raise DatabaseURLError(
                f"unsupported database {self.safe_url}: autorl stores its studies in SQLite or "
                f"PostgreSQL; give --db (AUTORL_DATABASE_URL) as {_URL_FORMS}"
            )
        kwargs: dict[str, Any] = {"pool_pre_ping": True}
        if self.backend == "sqlite":
            kwargs["connect_args"] = {"timeout": SQLITE_BUSY_TIMEOUT_S, "check_same_thread": False}
            kwargs.update(pool_size=pool_size, max_overflow=2 * pool_size)
            if self.url.rstrip("/") in ("sqlite:", "sqlite://") or ":memory:" in self.url:
                raise DatabaseURLError("an in-memory SQLite database cannot be shared; give a file")
            _sqlite_file(Path(self.url.split("///", 1)[-1]), create=create)
        else:
            kwargs.update(pool_size=pool_size, max_overflow=2 * pool_size)
        self.engine = create_engine(self.url, **kwargs)
        if self.backend == "sqlite":
            _configure_sqlite(self.engine)
        self._writer = self.engine.execution_options(autorl_write=True)
        self._reader = self.engine.execution_options(autorl_write=False)
        # Statements that stand alone skip BEGIN and COMMIT on PostgreSQL: two round trips of
        # the heartbeat's three. (psycopg sets autocommit on the connection, client-side.)
        self._autocommit = (
            self.engine.execution_options(isolation_level="AUTOCOMMIT", autorl_write=True)
            if self.backend == "postgresql"
            else None
        )
        # SQLite admits one writer at a time and makes the others poll with growing sleeps, which
        # gives seconds-long tails under load. Queueing this process's writers on a lock first
        # leaves SQLite's busy timeout only for writers in other processes.
        self._write_lock = threading.Lock() if self.backend == "sqlite" else None
        self._checkpointer = _Checkpointer(self.engine) if self.backend == "sqlite" else None

    @contextmanager
    def transaction(self, *, write: bool, single: bool = False) -> Iterator[Session]:
        """`single=True`: each statement of the block is atomic on its own and the block as a
        whole need not be (PostgreSQL then runs it in autocommit mode; SQLite, in process,
        gains nothing from that and runs a transaction as usual)."""
        bind = self._autocommit if single else None  # None (the usual) on SQLite
        if write and self._write_lock is not None:
            with self._write_lock, self._transaction(write=True) as session:
                yield session
        else:
            with self._transaction(write=write, bind=bind) as session:
                yield session

    @contextmanager
    def _transaction(self, *, write: bool, bind: Engine | None = None) -> Iterator[Session]:
        if bind is None:
            bind = self._writer if write else self._reader
        session = Session(bind=bind, expire_on_commit=False)
        try:
            with session.begin():
                yield session
        except (OperationalError, DBAPIError) as exc:
            if isinstance(exc, OperationalError) or exc.connection_invalidated:
                log.warning("database unavailable: %s", exc.orig)
                raise UnavailableError(f"the database is busy or unreachable: {exc.orig}") from exc
            raise
        finally:
            session.close()

    def dispose(self) -> None:
        if self._checkpointer is not None:
            self._checkpointer.stop()
        self.engine.dispose()


class _Checkpointer:
    """Moves SQLite's WAL into the database file every `INTERVAL_S`, on a thread of its own.

    SQLite otherwise checkpoints inside the commit that makes the WAL pass 1000 pages: that
    commit copies and syncs megabytes while holding the write lock, and every writer queued
    behind it waits (write p99 of hundreds of ms at a hundred workers, bench/scale.py). A
    PASSIVE checkpoint waits for nobody and blocks no writer; the automatic one stays as the
    fallback."""

    INTERVAL_S = 1.0

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="autorl-checkpoint", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.INTERVAL_S):
            try:
                # The DBAPI connection runs in autocommit (see _configure_sqlite), so the PRAGMA
                # runs outside any transaction, as a checkpoint must.
                raw = self._engine.raw_connection()
                try:
                    cursor = raw.cursor()
                    cursor.execute("PRAGMA wal_checkpoint(PASSIVE)")
                    cursor.close()
                finally:
                    raw.close()
            except Exception:  # a busy or vanished file: the next round, or SQLite's own
                log.debug("WAL checkpoint failed", exc_info=True)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


# --- migrations -------------------------------------------------------------------------------


def alembic_config(db: Database) -> Config:
    from autorl import migrations

    cfg = Config()
    cfg.set_main_option("script_location", str(Path(migrations.__file__).parent))
    cfg.attributes["engine"] = db.engine
    return cfg


def head_revision(db: Database) -> str | None:
    return ScriptDirectory.from_config(alembic_config(db)).get_current_head()


@contextmanager
def reachable(db: Database) -> Iterator[None]:
    """Start-up's first contact with the database: a database that is down or refuses the
    connection is UnavailableError in one line that names it (password hidden)."""
    try:
        yield
    except OperationalError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
        raise UnavailableError(
            f"cannot connect to the database {db.safe_url}: {reason} (is it running, and is "
            "--db / AUTORL_DATABASE_URL right?)"
        ) from None


def current_revision(db: Database) -> str | None:
    with reachable(db), db.engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(db: Database, revision: str = "head") -> None:
    """Apply migrations, serialized across processes (PostgreSQL advisory lock; on SQLite each
    migration's own BEGIN IMMEDIATE does it)."""
    if db.backend == "postgresql":
        with reachable(db), db.engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": _PG_MIGRATION_LOCK})
            conn.commit()
            try:
                command.upgrade(alembic_config(db), revision)
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": _PG_MIGRATION_LOCK})
                conn.commit()
    else:
        _upgrade_sqlite(db, revision)


def _upgrade_sqlite(db: Database, revision: str) -> None:
    """A migration that rebuilds a table (Alembic's batch mode: copy, drop, rename) must not run
    with foreign keys on: SQLite would empty the dropped table first, and its ON DELETE CASCADE
    would empty the tables that refer to it. They are off for the upgrade (a pragma that acts
    only outside a transaction: the connection is in autocommit, see _configure_sqlite), checked
    after it, and on again."""
    with reachable(db), db.engine.connect() as conn:
        raw = conn.connection.driver_connection
        assert raw is not None
        raw.execute("PRAGMA foreign_keys=OFF")
        try:
            cfg = alembic_config(db)
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
            broken = raw.execute("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise SchemaOutdatedError(f"the upgrade left rows without their parent: {broken}")
        finally:
            raw.execute("PRAGMA foreign_keys=ON")


def ensure_schema(db: Database, *, auto_upgrade: bool = True) -> None:
    """Upgrade an empty database; refuse an outdated one with the command that fixes it."""
    head, current = head_revision(db), current_revision(db)
    if current == head:
        return
    if current is None:
        foreign = [t for t in inspect(db.engine).get_table_names() if t != "alembic_version"]
        if foreign:
            raise SchemaOutdatedError(
                f"the database has tables {foreign[:5]} but no autorl schema version; "
                "point --db at an empty database or one made by autorl"
            )
        if auto_upgrade:
            log.info("empty database: applying migrations up to %s", head)
            upgrade(db)
            return
    raise SchemaOutdatedError(
        f"the database schema is at revision {current}, this server needs {head}: "
        "run `autorl db upgrade --db URL` (back the database up first)"
    )
