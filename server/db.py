"""Engines, transactions and migrations: the one place that knows about database drivers.

SQLite is the embedded default: WAL mode so readers never block the writer, a busy timeout so
concurrent writers wait instead of failing, and write transactions that take the lock up front
(BEGIN IMMEDIATE) so two transactions never both read and then both try to upgrade to a write lock
(the "database is locked" failures Optuna users report). PostgreSQL goes through psycopg 3; there
a write transaction locks the rows it changes (SELECT ... FOR UPDATE in the store).
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, inspect, make_url, text
from sqlalchemy.exc import ArgumentError, DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from sqlalchemy.orm import Session

from .errors import DatabaseURLError, SchemaOutdatedError, UnavailableError

log = logging.getLogger(__name__)

# Defaults of the database limits (Settings.db_*): how long to wait for a new connection, for
# one statement (PostgreSQL's statement_timeout; on SQLite the busy timeout, how long a writer
# waits for the file's lock), and for a free connection of the pool before answering 503.
CONNECT_TIMEOUT_S = 5.0
STATEMENT_TIMEOUT_S = 30.0
POOL_TIMEOUT_S = 5.0
# A frozen PostgreSQL (stopped, its host hung) enforces no statement_timeout and its kernel
# still acknowledges every packet: the client would wait forever. A transaction still running
# this long after its statement timeout has its socket shut down (see _Watchdog).
WATCHDOG_GRACE_S = 2.0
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


def _configure_sqlite(engine: Engine, busy_timeout_s: float) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Let SQLAlchemy's BEGIN below drive transactions instead of the sqlite3 module.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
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
    retry can cure (locks, lost connections, a full pool, a statement past its timeout) into
    UnavailableError, so no driver exception crosses into the API layer. Every wait is bounded
    (see the *_TIMEOUT_S defaults above), so a database that is gone or frozen costs a request
    seconds and a 503, never a thread for good.
    """

    def __init__(
        self,
        url: str,
        *,
        pool_size: int = 10,
        connect_timeout: float = CONNECT_TIMEOUT_S,
        statement_timeout: float = STATEMENT_TIMEOUT_S,
        pool_timeout: float = POOL_TIMEOUT_S,
        create: bool = True,
    ) -> None:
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
        self.statement_timeout = statement_timeout
        self.pool_timeout = pool_timeout
        kwargs: dict[str, Any] = {
            "pool_pre_ping": True,
            "pool_size": pool_size,
            "max_overflow": 2 * pool_size,
            "pool_timeout": pool_timeout,
        }
        if self.backend == "sqlite":
            kwargs["connect_args"] = {"timeout": statement_timeout, "check_same_thread": False}
            if self.url.rstrip("/") in ("sqlite:", "sqlite://") or ":memory:" in self.url:
                raise DatabaseURLError("an in-memory SQLite database cannot be shared; give a file")
            _sqlite_file(Path(self.url.split("///", 1)[-1]), create=create)
        else:
            # libpq's connect_timeout is whole seconds, at least 2.
            kwargs["connect_args"] = {
                "connect_timeout": max(2, math.ceil(connect_timeout)),
                "options": f"-c statement_timeout={int(statement_timeout * 1000)}",
            }
        self.engine = create_engine(self.url, **kwargs)
        if self.backend == "sqlite":
            _configure_sqlite(self.engine, statement_timeout)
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
        self._watchdog: _Watchdog | None = None
        if self.backend == "postgresql":
            self._watchdog = _Watchdog(statement_timeout + WATCHDOG_GRACE_S)
            _watch_pings(self.engine, self._watchdog)

    @contextmanager
    def transaction(self, *, write: bool, single: bool = False) -> Iterator[Session]:
        """`single=True`: each statement of the block is atomic on its own and the block as a
        whole need not be (PostgreSQL then runs it in autocommit mode; SQLite, in process,
        gains nothing from that and runs a transaction as usual)."""
        bind = self._autocommit if single else None  # None (the usual) on SQLite
        if write and self._write_lock is not None:
            # Bounded like SQLite's own wait for the file: a writer stuck on a lock held
            # elsewhere must not queue every other writer of this process behind it for good.
            if not self._write_lock.acquire(timeout=self.statement_timeout):
                raise UnavailableError(
                    f"the database stayed locked for {self.statement_timeout:g} s (another "
                    "process holds it); nothing was done"
                )
            try:
                with self._transaction(write=True) as session:
                    yield session
            finally:
                self._write_lock.release()
        else:
            with self._transaction(write=write, bind=bind) as session:
                yield session

    @contextmanager
    def _transaction(self, *, write: bool, bind: Engine | None = None) -> Iterator[Session]:
        if bind is None:
            bind = self._writer if write else self._reader
        session = Session(bind=bind, expire_on_commit=False)
        watched = None
        try:
            with session.begin():
                if self._watchdog is not None:
                    # The connection now (the first statement would take it anyway), so that
                    # the watchdog knows its socket for the whole transaction.
                    raw = session.connection().connection.dbapi_connection
                    watched = session.info["autorl_watched"] = self._watchdog.watch(raw)
                yield session
        except PoolTimeout as exc:
            log.warning("database pool exhausted: %s", exc)
            raise UnavailableError(
                f"every database connection stayed busy for {self.pool_timeout:g} s; nothing "
                "was done"
            ) from exc
        except (OperationalError, DBAPIError) as exc:
            if isinstance(exc, OperationalError) or exc.connection_invalidated:
                log.warning("database unavailable: %s", exc.orig)
                raise UnavailableError(f"the database is busy or unreachable: {exc.orig}") from exc
            raise
        finally:
            session.close()  # its reset (a rollback) is a round trip too: still watched
            if watched is not None and self._watchdog is not None:
                self._watchdog.forget(watched)

    def still_going(self, session: Session) -> None:
        """The transaction of `session` just finished a statement: the database is not frozen,
        so the watchdog's limit counts from now (a long transaction of many short statements,
        such as a study's import, is not taken for a hung one)."""
        token = session.info.get("autorl_watched")
        if token is not None and self._watchdog is not None:
            self._watchdog.renew(token)

    def ping(self) -> None:
        """One round trip to the database (readiness); UnavailableError if it fails."""
        with self.transaction(write=False) as s:
            s.execute(text("SELECT 1"))

    def dispose(self) -> None:
        if self._checkpointer is not None:
            self._checkpointer.stop()
        if self._watchdog is not None:
            self._watchdog.stop()
        self.engine.dispose()


class _Watchdog:
    """Shuts down the socket of a PostgreSQL transaction that runs past `limit_s`.

    statement_timeout is the server's to enforce; a server that is stopped (SIGSTOP, a hung VM,
    a partition that keeps the TCP connection up) enforces nothing, and psycopg then waits on
    the socket forever, holding the request's thread and a pool connection. Shutting the socket
    down makes that wait end in an error (a lost connection: 503), and SQLAlchemy drops the
    connection from the pool. One thread for all transactions, waking twice a second."""

    TICK_S = 0.5

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self._lock = threading.Lock()
        self._watched: dict[int, tuple[float, Any]] = {}  # token -> (deadline, DBAPI connection)
        self._next = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="autorl-db-watchdog", daemon=True)
        self._thread.start()

    def watch(self, dbapi_conn: Any) -> int:
        with self._lock:
            self._next += 1
            self._watched[self._next] = (time.monotonic() + self.limit_s, dbapi_conn)
            return self._next

    def renew(self, token: int) -> None:
        with self._lock:
            if token in self._watched:
                self._watched[token] = (time.monotonic() + self.limit_s, self._watched[token][1])

    def forget(self, token: int) -> None:
        with self._lock:
            self._watched.pop(token, None)

    def _run(self) -> None:
        while not self._stop.wait(self.TICK_S):
            now = time.monotonic()
            with self._lock:
                late = [t for t, (deadline, _) in self._watched.items() if deadline < now]
                conns = [self._watched.pop(t)[1] for t in late]
            for conn in conns:
                _shut_down(conn)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _watch_pings(engine: Engine, watchdog: _Watchdog) -> None:
    """The pool's ping of a connection it hands out (pool_pre_ping) runs before the transaction
    has the connection to watch, and on a frozen server it would wait forever too: it is
    watched the same way."""
    ping = engine.dialect.do_ping

    def watched_ping(dbapi_conn: Any) -> bool:
        token = watchdog.watch(dbapi_conn)
        try:
            return ping(dbapi_conn)
        finally:
            watchdog.forget(token)

    engine.dialect.do_ping = watched_ping  # type: ignore[method-assign,assignment]


def _shut_down(dbapi_conn: Any) -> None:
    """End the connection's socket under psycopg's feet (its blocked read then fails)."""
    try:
        fd = dbapi_conn.pgconn.socket
        log.warning("a database transaction ran past its timeout; dropping its connection")
        # fromfd duplicates the descriptor; shutdown acts on the socket both share.
        with socket.fromfd(fd, socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.shutdown(socket.SHUT_RDWR)
    except (OSError, AttributeError, ValueError):  # closed meanwhile, or not psycopg's
        log.debug("could not shut a database socket down", exc_info=True)


def _wall() -> datetime:
    return datetime.now(timezone.utc)


class DatabaseClock:
    """The store's clock: the database's time, carried forward on this process's monotonic
    clock between readings, so that every server on one database judges leases by one clock
    and a step of a server's wall clock (an NTP jump, a VM restored) moves no lease.

    On PostgreSQL it reads `clock_timestamp()` at first use and every `RESYNC_S` after (one
    query, by whichever request finds the reading stale; a failed one keeps the last). SQLite's
    only clock is this machine's, the same for every process that can open the file: it is read
    once, and carried forward from there on the monotonic clock."""

    RESYNC_S = 60.0

    def __init__(
        self,
        db: Database,
        *,
        wall: Callable[[], datetime] = _wall,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._db, self._wall, self._monotonic = db, wall, monotonic
        self._anchor: tuple[datetime, float] | None = None  # (time then, monotonic then)
        self._lock = threading.Lock()

    def __call__(self) -> datetime:
        now = self._monotonic()
        anchor = self._anchor
        stale = anchor is None or (
            self._db.backend == "postgresql" and now - anchor[1] >= self.RESYNC_S
        )
        # One reader at a time; the others go on with the last reading (the first ones wait).
        if stale and self._lock.acquire(blocking=anchor is None):
            try:
                if self._anchor is anchor:  # nobody read it meanwhile
                    self._anchor = self._read(anchor)
            finally:
                self._lock.release()
            anchor = self._anchor
        assert anchor is not None
        at, then = anchor
        return at + timedelta(seconds=now - then)

    def _read(self, last: tuple[datetime, float] | None) -> tuple[datetime, float]:
        if self._db.backend != "postgresql":
            return last or (self._wall(), self._monotonic())
        try:
            before = self._monotonic()
            with self._db.transaction(write=False) as s:
                at = s.execute(text("SELECT clock_timestamp()")).scalar_one()
            return at.astimezone(timezone.utc), (before + self._monotonic()) / 2
        except Exception:  # the database is away: keep the last reading (or this machine's)
            log.warning("cannot read the database's clock", exc_info=True)
            return last or (self._wall(), self._monotonic())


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
