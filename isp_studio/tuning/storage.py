"""Optuna storages of `isp-studio tune`: a journal file per study, or PostgreSQL.

- Default: Optuna's journal file backend (`optuna.storages.journal.JournalFileBackend` with a
  `JournalFileOpenLock`), one file per study in `paths.studies_dir()`. Several processes on one
  machine append to it safely under the lock. (SQLite is not used: with several writers it
  fails with "database is locked".)
- `postgresql+psycopg://user@host:port/db` (or `postgresql://`, read with psycopg 3): an
  `RDBStorage` that workers on many machines share. Its heartbeat (`HEARTBEAT_INTERVAL_S`) lets
  any worker fail the trial of a worker that stopped beating for `HEARTBEAT_GRACE_S`, wherever
  it ran; Optuna's `optimize` does that before each trial. The first workers to reach a new
  database create Optuna's tables one at a time, under a PostgreSQL advisory lock
  (`SCHEMA_LOCK_KEY`). Without it, four processes started at once on a fresh database failed
  2, 3 and 1 of four in 3 rounds (`UniqueViolation` on pg_type, `DuplicateTable` "studies").

Whatever the storage, each trial records the host and process id of the worker running it
(`WORKER_ATTR`), and `fail_dead_trials` fails the running trials of this host whose process is
gone: a worker killed mid-trial (SIGKILL, the OOM killer) leaves its trial failed, not running
forever, and the study goes on. The journal has no heartbeat, and it is local to one machine,
where the process table is the heartbeat.
"""

from __future__ import annotations

import contextlib
import os
import socket
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import optuna

__all__ = [
    "HEARTBEAT_GRACE_S",
    "HEARTBEAT_INTERVAL_S",
    "JOURNAL_LOCK_GRACE_S",
    "SCHEMA_LOCK_KEY",
    "WORKER_ATTR",
    "StorageError",
    "fail_dead_trials",
    "journal_path",
    "open_storage",
    "record_worker",
]

#: Seconds between two heartbeats of a running trial (PostgreSQL only).
HEARTBEAT_INTERVAL_S = 5
#: A running trial without a heartbeat for this long is failed by the next worker to start one.
HEARTBEAT_GRACE_S = 30
#: A journal lock file not touched for this long belongs to a killed writer and is broken (Optuna's
#: default, 30 s, stalls every other worker that long after a worker is killed while it writes;
#: an append holds the lock for milliseconds).
JOURNAL_LOCK_GRACE_S = 5
#: Trial user attribute holding `"host:pid"` of the worker running it.
WORKER_ATTR = "worker"

#: The PostgreSQL advisory lock (a database-wide 64-bit key) under which a worker opens the
#: storage, so that Optuna creates or upgrades its tables in one process at a time.
SCHEMA_LOCK_KEY = 0x15B5_7D10_0000_0001

_RDB_SCHEMES = ("postgresql+psycopg://", "postgresql://")


class StorageError(ValueError):
    """A `--storage` value that cannot be used; the message says what is expected."""


def journal_path(study_name: str, studies_dir: Path) -> Path:
    """The journal file of a study: `<studies_dir>/<study_name>.journal`."""
    return studies_dir / f"{study_name}.journal"


def open_storage(
    url: str | None, study_name: str, studies_dir: Path
) -> optuna.storages.BaseStorage:
    """The storage `--storage` names (None: the study's journal file, created if missing).

    Raises:
        StorageError: for a URL that is neither PostgreSQL nor empty.
    """
    import optuna

    if url is None:
        from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock

        path = str(journal_path(study_name, studies_dir))
        lock = JournalFileOpenLock(path, grace_period=JOURNAL_LOCK_GRACE_S)
        return optuna.storages.journal.JournalStorage(JournalFileBackend(path, lock_obj=lock))
    if not url.startswith(_RDB_SCHEMES):
        raise StorageError(
            f"--storage: expected postgresql+psycopg://user@host:port/db, got {url!r} "
            "(without --storage each study has its own journal file)"
        )
    if url.startswith("postgresql://"):
        url = "postgresql+psycopg://" + url.removeprefix("postgresql://")
    with warnings.catch_warnings():
        # The heartbeat is experimental in Optuna 5; it is what fails the trial of a worker
        # killed on another machine, so it is used deliberately.
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        try:
            with _schema_lock(url):
                return optuna.storages.RDBStorage(
                    url,
                    heartbeat_interval=HEARTBEAT_INTERVAL_S,
                    grace_period=HEARTBEAT_GRACE_S,
                    engine_kwargs={"pool_pre_ping": True},
                )
        except Exception as err:  # sqlalchemy's OperationalError etc.: one line for the CLI
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise StorageError(f"--storage: cannot open {url}: {first}") from None


@contextlib.contextmanager
def _schema_lock(url: str) -> Iterator[None]:
    """Hold `SCHEMA_LOCK_KEY` on the database of `url` (a connection of its own) meanwhile.

    A session-level advisory lock: it waits while another worker holds it, and PostgreSQL
    releases it if this process dies holding it.
    """
    import sqlalchemy

    engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
    try:
        with engine.connect() as connection:
            key = {"key": SCHEMA_LOCK_KEY}
            connection.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), key)
            try:
                yield
            finally:
                connection.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:key)"), key)
    finally:
        engine.dispose()


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def record_worker(trial: optuna.Trial) -> None:
    """Mark `trial` as run by this process (see `fail_dead_trials`)."""
    trial.set_user_attr(WORKER_ATTR, _worker_id())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it exists
        return True
    return True


def fail_dead_trials(storage: optuna.storages.BaseStorage, study_name: str) -> list[int]:
    """Fail every running trial of this host whose worker process is gone.

    Returns:
        The numbers of the trials it failed.
    """
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import TrialState

    host = socket.gethostname()
    study_id = storage.get_study_id_from_name(study_name)
    failed = []
    for trial in storage.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
        worker = str(trial.user_attrs.get(WORKER_ATTR, ""))
        worker_host, _, pid_text = worker.rpartition(":")
        if worker_host != host or not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, trial.number)
        try:
            storage.set_trial_state_values(trial_id, state=TrialState.FAIL)
        except UpdateFinishedTrialError:  # finished (or failed by another worker) in the meantime
            continue
        failed.append(trial.number)
    return failed
