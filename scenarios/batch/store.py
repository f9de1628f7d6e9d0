"""The durable results store: one SQLite file (WAL), one row per job, keyed by the config hash.

A 'skipped' row is a stress scene without an adversary candidate (its reason in the summary). The
scenes table counts each scene key's nominal rollouts: computed once, then shared by every job of it.

Only the driver writes. A run's row is written in one transaction when the run finishes, and a
run counts as finished only once that transaction has committed, so a batch killed at any moment
(kill -9 included) loses at most the runs in flight and never leaves a half-written row. The
UNIQUE hash makes a second row for the same configuration impossible; a 'done' or 'skipped' row is
never overwritten (a 'failed' one is, when failures are retried).
"""
from __future__ import annotations

import json
import math
import os
import sqlite3
import time
from pathlib import Path
from typing import Any

from .task import RunRecord

STORE_NAME = "results.sqlite"
SCHEMA_VERSION = 2  # 2: 'skipped' rows, the scenes table

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    config_hash   TEXT PRIMARY KEY NOT NULL UNIQUE,
    grid          TEXT NOT NULL,
    scenario      TEXT NOT NULL,
    planner       TEXT NOT NULL,
    network       TEXT NOT NULL,
    traffic_model TEXT NOT NULL,
    seed          INTEGER,
    status        TEXT NOT NULL CHECK (status IN ('done', 'skipped', 'failed')),
    error_kind    TEXT,
    error         TEXT,
    detail        TEXT,
    factors       TEXT NOT NULL,
    config        TEXT NOT NULL,
    summary       TEXT NOT NULL,
    run_dir       TEXT,
    result_path   TEXT,
    log_path      TEXT,
    fcd_path      TEXT,
    started_at    REAL,
    finished_at   REAL,
    wall_s        REAL,
    worker        TEXT,
    attempts      INTEGER NOT NULL DEFAULT 1,
    versions      TEXT
);
CREATE INDEX IF NOT EXISTS runs_status ON runs (status);
CREATE TABLE IF NOT EXISTS grids (name TEXT NOT NULL, text TEXT NOT NULL, started_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS scenes (
    scene_key   TEXT PRIMARY KEY NOT NULL,
    status      TEXT NOT NULL,
    error_kind  TEXT,
    error       TEXT,
    summary     TEXT NOT NULL,
    config      TEXT NOT NULL,
    path        TEXT,
    rollouts    INTEGER NOT NULL DEFAULT 1,
    wall_s      REAL,
    finished_at REAL,
    worker      TEXT
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

COLUMNS = ("config_hash", "grid", "scenario", "planner", "network", "traffic_model", "seed", "status",
           "error_kind", "error", "detail", "factors", "config", "summary", "run_dir", "result_path",
           "log_path", "fcd_path", "started_at", "finished_at", "wall_s", "worker", "versions")


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats (an infinite TTC) become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _json(value: Any) -> str:
    return json.dumps(_clean(value), sort_keys=True, allow_nan=False)


def store_path(path: str | Path) -> Path:
    """A batch directory or the store file itself -> the store file."""
    path = Path(path)
    return path / STORE_NAME if path.is_dir() or not path.suffix else path


STORE = "results store"
STORE_HINT = "it is left as it is; move it away or use another batch directory"


def _read_only(path: Path) -> sqlite3.Connection:
    """A connection that cannot change the file; `immutable` also creates no -wal/-shm beside a file that
    has none (nothing writes it then: the batch holds its lock, a watcher's store has its -wal)."""
    flags = "mode=ro" if path.with_name(path.name + "-wal").exists() else "immutable=1"
    return sqlite3.connect(f"{path.resolve().as_uri()}?{flags}", uri=True, timeout=30.0)


def _columns(conn: sqlite3.Connection, table: str) -> set[str]:
    return {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}


def _schema_problem(conn: sqlite3.Connection) -> str | None:
    """Why the database is not a results store this version can use (None: it is one)."""
    if conn.execute("PRAGMA quick_check").fetchone()[0] != "ok":
        return "is a damaged SQLite database (PRAGMA quick_check fails)"
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not {"meta", "runs"} <= tables:
        return "is an SQLite database without a results store's tables (meta, runs)"
    row = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    if row is None or not str(row[0]).isdigit():
        return "is an SQLite database without a results store's schema version"
    if int(row[0]) > SCHEMA_VERSION:
        return f"has schema version {row[0]}, newer than this sumo-bridge's {SCHEMA_VERSION}"
    missing = sorted(set(COLUMNS) - _columns(conn, "runs"))
    if "scenes" in tables:
        missing += sorted({"scene_key", "status", "summary", "config", "path", "rollouts"} - _columns(conn, "scenes"))
    return f"has a runs or scenes table without columns {', '.join(missing)}" if missing else None


def check_store_file(path: Path) -> None:
    """An existing store file is checked read-only before anything writes to it, so a file that is not
    ours (empty, random bytes, another schema) is a one-line UserError and is never migrated or added to."""
    from networks.files import SQLITE_MAGIC, expect, expect_magic, file_error

    expect_magic(path, SQLITE_MAGIC, STORE, "an SQLite database", STORE_HINT)
    try:
        conn = _read_only(path)
        try:
            problem = _schema_problem(conn)
        finally:
            conn.close()
    except sqlite3.Error as err:
        raise file_error(path, STORE, err, STORE_HINT) from None
    expect(problem is None, path, STORE, problem or "", STORE_HINT)


class ResultStore:
    def __init__(self, path: str | Path, create: bool = True):
        from networks.errors import UserError

        self.path = store_path(path)
        if not create and not self.path.is_file():
            raise UserError(f"no results store at {self.path}")
        if self.path.exists():
            check_store_file(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        self.conn.row_factory = sqlite3.Row
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=FULL")
        self.conn.execute("PRAGMA busy_timeout=30000")
        if create:
            self._migrate()
            self.conn.executescript(SCHEMA)
            self.conn.execute("INSERT OR REPLACE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))

    def _migrate(self) -> None:
        """A version-1 store: its runs table's status check predates 'skipped'; rebuild it, rows kept."""
        has = self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'meta'").fetchone()
        version = self.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() if has else None
        if version is None or int(version[0]) >= SCHEMA_VERSION:
            return
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            self.conn.execute("ALTER TABLE runs RENAME TO runs_v1")
            self.conn.execute("DROP INDEX IF EXISTS runs_status")
            self.conn.execute(SCHEMA.split("CREATE INDEX")[0].strip().rstrip(";"))
            self.conn.execute("INSERT INTO runs SELECT * FROM runs_v1")
            self.conn.execute("DROP TABLE runs_v1")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _rel(self, path: str | Path | None) -> str | None:
        """Paths inside the batch directory are stored relative to it, so the directory can move."""
        if path is None:
            return None
        p = Path(path).resolve()
        try:
            return str(p.relative_to(self.path.parent.resolve()))
        except ValueError:
            return str(p)

    def resolve(self, stored: str | None) -> Path | None:
        if stored is None:
            return None
        p = Path(stored)
        return p if p.is_absolute() else self.path.parent / p

    def rescored(self, config_hash: str, summary: dict, versions: dict) -> None:
        """Replace a finished row's numbers with those the current metric code gives its stored logs."""
        with self.conn:
            self.conn.execute("UPDATE runs SET summary = ?, versions = ? WHERE config_hash = ?",
                              (_json(summary), _json(versions), config_hash))

    def note_grid(self, name: str, text: str) -> None:
        with self.conn:
            self.conn.execute("INSERT INTO grids VALUES (?, ?, ?)", (name, text, time.time()))

    def finished(self, retry_failed: bool = False) -> set[str]:
        """Hashes not to run again: 'done' and 'skipped' rows, and 'failed' ones unless failures are retried."""
        query = "SELECT config_hash FROM runs" + (" WHERE status != 'failed'" if retry_failed else "")
        return {row[0] for row in self.conn.execute(query)}

    def scenes(self, retry_failed: bool = False) -> dict[str, dict]:
        """Scene rollouts on record by key (failed ones only while failures are not retried)."""
        out = {}
        for r in self.conn.execute("SELECT * FROM scenes"):
            d = dict(r)
            if retry_failed and d["status"] == "failed":
                continue
            d = self._decoded(d, ("summary",))
            d["path"] = self.resolve(d["path"])
            out[d["scene_key"]] = d
        return out

    def record_scene(self, config: dict, rec: RunRecord) -> None:
        """Commit one rollout; `rollouts` counts how often the key was computed."""
        row = {"scene_key": rec.config_hash, "status": rec.status, "error_kind": rec.error_kind,
               "error": rec.error, "summary": _json(rec.summary), "config": _json(config),
               "path": self._rel(rec.run_dir) if rec.run_dir else None, "wall_s": rec.wall_s,
               "finished_at": rec.finished_at, "worker": rec.worker}
        names = ", ".join(row)
        marks = ", ".join(f":{c}" for c in row)
        updates = ", ".join(f"{c} = excluded.{c}" for c in row if c != "scene_key")
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            self.conn.execute(f"INSERT INTO scenes ({names}) VALUES ({marks}) ON CONFLICT(scene_key) DO UPDATE SET "
                              f"{updates}, rollouts = scenes.rollouts + 1", row)

    def record(self, grid: str, factors: dict, config: dict, rec: RunRecord) -> None:
        """Commit one finished run (one transaction); a 'done' row already there is left alone."""
        run_dir = Path(rec.run_dir) if rec.run_dir else None
        files = {name: (run_dir / name if run_dir and (run_dir / name).exists() else None)
                 for name in ("result.json", "runlog.npz", "fcd.xml")}
        row = {
            "config_hash": rec.config_hash, "grid": grid, "scenario": factors["scenario"],
            "planner": factors["planner"], "network": factors["network"], "traffic_model": factors["traffic_model"],
            "seed": factors.get("seed"), "status": rec.status, "error_kind": rec.error_kind, "error": rec.error,
            "detail": rec.detail, "factors": _json(factors), "config": _json(config), "summary": _json(rec.summary),
            "run_dir": self._rel(run_dir), "result_path": self._rel(files["result.json"]),
            "log_path": self._rel(files["runlog.npz"]), "fcd_path": self._rel(files["fcd.xml"]),
            "started_at": rec.started_at, "finished_at": rec.finished_at, "wall_s": rec.wall_s,
            "worker": rec.worker, "versions": _json(rec.versions),
        }
        names = ", ".join(COLUMNS)
        marks = ", ".join(f":{c}" for c in COLUMNS)
        updates = ", ".join(f"{c} = excluded.{c}" for c in COLUMNS if c != "config_hash")
        with self.conn:  # BEGIN ... COMMIT
            self.conn.execute("BEGIN IMMEDIATE")
            self.conn.execute(
                f"INSERT INTO runs ({names}) VALUES ({marks}) ON CONFLICT(config_hash) DO UPDATE SET {updates}, "
                "attempts = runs.attempts + 1 WHERE runs.status = 'failed'", row)

    def rows(self, status: str | None = None) -> list[dict]:
        query = "SELECT * FROM runs" + (" WHERE status = ?" if status else "") + " ORDER BY finished_at"
        return [self._decoded(dict(r)) for r in self.conn.execute(query, (status,) if status else ())]

    def _decoded(self, row: dict, keys: tuple[str, ...] = ("factors", "config", "summary", "versions")) -> dict:
        """A row with its JSON columns parsed; a column that is not a JSON object names the store."""
        from networks.files import bad_file, one_line

        for key in keys:
            try:
                row[key] = json.loads(row[key]) if row[key] else {}
            except (TypeError, ValueError) as err:
                raise bad_file(self.path, STORE, f"has a row whose {key} is not JSON ({one_line(err)})") from None
            if not isinstance(row[key], dict):
                raise bad_file(self.path, STORE, f"has a row whose {key} is not a JSON object")
        return row

    def counts(self) -> dict[str, int]:
        return {r[0]: r[1] for r in self.conn.execute("SELECT status, COUNT(*) FROM runs GROUP BY status")}


def done_count(path: str | Path) -> int:
    """Committed 'done' rows, read without creating anything (for watchers and tests)."""
    p = store_path(path)
    if not p.is_file():
        return 0
    conn = sqlite3.connect(f"file:{p}?mode=ro", uri=True, timeout=10.0)
    try:
        return conn.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
    except sqlite3.OperationalError:
        return 0
    finally:
        conn.close()


def lock_batch_dir(out: Path):
    """Exclusive lock on the batch directory (released by the OS even on kill -9)."""
    import fcntl

    from networks.errors import UserError

    out.mkdir(parents=True, exist_ok=True)
    fh = open(out / ".batch.lock", "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise UserError(f"another batch is running on {out} (it holds {out / '.batch.lock'})") from None
    fh.write(str(os.getpid()))
    fh.flush()
    return fh
