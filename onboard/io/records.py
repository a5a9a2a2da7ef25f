"""Run records on the boat: one directory per run, a size cap, and a CSV that survives a crash.

A companion computer's SD card fills up and its power gets cut. So:
- each run gets its own directory `<boat>-<YYYYmmddTHHMMSSZ>-<pid>` (UTC, so names sort by
  time), and `prune_runs` removes the oldest runs until the total is under a cap, never the
  current one (a run started before the clock was set, e.g. on a Raspberry Pi without RTC
  before its GNSS/NTP sync, carries that wrong time in its name and sorts by it);
- `CsvRecord` buffers rows and hands them to the kernel in whole lines at most every
  `flush_interval_s` (a SIGKILL then loses at most that much), with an fsync each time (power
  loss loses at most that much more). The fsync runs on a thread of its own: on an SD card it
  can take a tenth of a second, which the control loop must not wait for. Earlier rows are
  never rewritten; the worst a crash leaves is a torn final line, which `read_rows` drops.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import logging
import os
import pwd
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType

log = logging.getLogger("usv.records")

_STAMP = "%Y%m%dT%H%M%SZ"
_RUN_NAME = re.compile(r"^(?P<boat>.+)-(?P<stamp>\d{8}T\d{6}Z)-(?P<pid>\d+)(?:\.(?P<n>\d+))?$")


def run_dir_name(boat_id: str, now_utc: datetime, pid: int) -> str:
    if now_utc.tzinfo is None:
        raise ValueError("now_utc must be timezone-aware (a naive time is ambiguous)")
    if not boat_id or "/" in boat_id or boat_id.startswith("."):
        raise ValueError(f"boat_id {boat_id!r} cannot name a directory")
    return f"{boat_id}-{now_utc.astimezone(UTC).strftime(_STAMP)}-{pid}"


class RecordsDirError(Exception):
    """The records directory, or a run directory in it, cannot be created: one line saying
    which path and why."""


def new_run_dir(
    root: Path, boat_id: str, now_utc: datetime | None = None, pid: int | None = None
) -> Path:
    """Create root/<boat>-<YYYYmmddTHHMMSSZ>-<pid>/ (a `.N` suffix if that exists already), and
    make its entry durable so the run's records are findable after a power cut. Raises
    RecordsDirError when that cannot be done."""
    name = run_dir_name(boat_id, now_utc or datetime.now(UTC), os.getpid() if pid is None else pid)
    try:
        if not root.is_dir():
            root.mkdir(parents=True, exist_ok=True)
            fsync_dir(root.parent)
        for n in range(1000):
            path = root / (name if n == 0 else f"{name}.{n}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            fsync_dir(root)
            return path
    except OSError as exc:
        raise RecordsDirError(_cannot_create(root, exc)) from exc
    raise RecordsDirError(f"{root / name}: no free run directory name")


def records_dir_problem(root: Path) -> str | None:
    """None when a run could create its directory under `root`, else why not, in one line.

    Tries it: creates what is missing of `root`, then a probe directory in it, and removes the
    probe and every directory it created, so that the check leaves the file system as it found
    it (a directory that existed stays, one that did not is not left behind).
    """
    missing: list[Path] = []
    p = root
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        probe = Path(tempfile.mkdtemp(prefix=".usv-probe-", dir=root))
        probe.rmdir()
    except OSError as exc:
        return _cannot_create(root, exc)
    finally:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
    return None


def _cannot_create(root: Path, exc: OSError) -> str:
    """`cannot create <root>: <why>`, naming the path that is in the way."""
    where = Path(exc.filename) if exc.filename else root
    if isinstance(exc, NotADirectoryError) or exc.errno == errno.ENOTDIR:
        blocker = next((a for a in (where, *where.parents) if a.exists()), where)
        why = f"{blocker} is not a directory"
    elif exc.errno == errno.EROFS:
        why = f"{where.parent} is on a read-only file system"
    elif isinstance(exc, PermissionError):
        why = f"permission denied in {where.parent} for user {_user()}"
    elif isinstance(exc, FileExistsError):
        why = f"{where} exists and is not a directory"
    else:
        why = f"{exc.strerror or exc} ({where})"
    return f"cannot create {root}: {why}"


def _user() -> str:
    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return str(os.geteuid())


def fsync_dir(path: Path) -> None:
    """fsync a directory, so that entries just created in it survive power loss."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _run_time(path: Path) -> datetime | None:
    m = _RUN_NAME.match(path.name)
    if m is None:
        return None
    try:
        return datetime.strptime(m["stamp"], _STAMP).replace(tzinfo=UTC)
    except ValueError:
        return None


def _tree_size(path: Path) -> int:
    """Bytes under path (apparent sizes; symlinks not followed); what vanished counts 0."""
    total = 0
    for dirpath, _dirs, files in os.walk(path, onerror=lambda _exc: None):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(dirpath, f)).st_size
    return total


def list_runs(root: Path) -> list[Path]:
    """The run directories under root, oldest first: by the time in the name, then mtime.
    Anything else under root (not named like a run) is left alone."""
    runs: list[tuple[datetime, float, str, Path]] = []
    try:
        entries = list(os.scandir(root))
    except FileNotFoundError:
        return []
    except OSError as exc:
        log.warning("cannot list runs in %s: %s", root, exc)
        return []
    for entry in entries:
        path = Path(entry.path)
        stamp = _run_time(path)
        try:
            if stamp is None or not entry.is_dir(follow_symlinks=False):
                continue
            mtime = entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue  # removed meanwhile
        runs.append((stamp, mtime, entry.name, path))
    runs.sort()
    return [r[3] for r in runs]


def prune_runs(root: Path, cap_bytes: int, keep: Path | None = None) -> list[Path]:
    """Remove the oldest run directories until the runs under root total at most cap_bytes.

    Never removes `keep` (the current run), even if it alone is over the cap. Tolerant of
    another process pruning at the same time and of files it may not delete: those are logged
    and skipped. Returns the directories removed."""
    runs = list_runs(root)
    sizes = {run: _tree_size(run) for run in runs}
    total = sum(sizes.values())
    keep_resolved = keep.resolve() if keep is not None else None
    removed: list[Path] = []
    for run in runs:
        if total <= cap_bytes:
            break
        if run.resolve() == keep_resolved:
            continue
        errors = _remove_tree(run)
        if errors:
            log.warning("prune %s: %d could not be removed (%s)", run, len(errors), errors[0])
            total -= sizes[run] - _tree_size(run)
        else:
            total -= sizes[run]
            removed.append(run)
            log.info("pruned %s (%.1f MB)", run.name, sizes[run] / 1e6)
    return removed


def _remove_tree(path: Path) -> list[str]:
    """rmtree that goes on past what it cannot delete; what was already gone is no error."""
    errors: list[str] = []

    def on_error(
        _func: Callable[..., object], failed: str, info: tuple[type, BaseException, object]
    ) -> None:
        if not isinstance(info[1], FileNotFoundError):
            errors.append(f"{failed}: {info[1]}")

    shutil.rmtree(path, onerror=on_error)
    return errors


class CsvRecord:
    """A crash-safe CSV: header, then rows appended in whole lines.

    `row()` only buffers. At most every `flush_interval_s` of wall time (checked on each row,
    so the loop's rows drive it) the buffer goes to the kernel in one write of whole lines and
    a background fsync is requested. Guarantee: a row is on disk after a SIGKILL if any later
    row() came `flush_interval_s` or more after it, and after a power cut one fsync later.
    Values must not contain newlines (each row is one line; `read_rows` relies on it).
    Re-opening an existing file appends, after cutting off a torn final line if there is one.
    """

    def __init__(
        self,
        path: Path,
        columns: Sequence[str],
        flush_interval_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        background_fsync: bool = True,
    ) -> None:
        self.path = path
        self.columns = tuple(columns)
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._buf = io.StringIO()
        self._csv = csv.writer(self._buf, lineterminator="\n")
        created = not path.exists()
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o644)
        size = _cut_torn_tail(self._fd, path)
        if created:
            fsync_dir(path.parent)
        if size == 0:
            self._csv.writerow(self.columns)
        self._last_flush_s: float | None = None  # the first row sets the time base
        self._sync_wanted = threading.Event()
        self._closing = False
        self._syncer: threading.Thread | None = None
        if background_fsync:
            self._syncer = threading.Thread(target=self._sync_loop, name="csv-fsync", daemon=True)
            self._syncer.start()
        self.flush()

    def row(self, values: Sequence[object], now_s: float | None = None) -> None:
        self._csv.writerow(values)
        now = self._clock() if now_s is None else now_s
        if self._last_flush_s is None:
            self._last_flush_s = now  # the header was flushed on opening
        elif now - self._last_flush_s >= self.flush_interval_s:
            self.flush()
            self._last_flush_s = now

    def flush(self) -> None:
        """Hand buffered rows to the kernel now and have them fsynced."""
        data = self._buf.getvalue().encode()
        self._buf.seek(0)
        self._buf.truncate()
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]
        if self._syncer is not None:
            self._sync_wanted.set()
        else:
            self._fsync()

    def _fsync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            log.warning("fsync %s: %s", self.path, exc)

    def _sync_loop(self) -> None:
        while True:
            self._sync_wanted.wait()
            self._sync_wanted.clear()
            if self._closing:
                return
            self._fsync()

    def close(self) -> None:
        if self._fd < 0:
            return
        self.flush()
        if self._syncer is not None:
            self._closing = True
            self._sync_wanted.set()
            self._syncer.join()
            self._syncer = None
        self._fsync()
        os.close(self._fd)
        self._fd = -1

    def __enter__(self) -> CsvRecord:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _cut_torn_tail(fd: int, path: Path) -> int:
    """Truncate the file after its last newline (a crash's torn line); the resulting size."""
    size = os.fstat(fd).st_size
    if size == 0:
        return 0
    pos = size
    chunk = 4096
    while pos > 0:
        start = max(0, pos - chunk)
        data = os.pread(fd, pos - start, start)
        if pos == size and data.endswith(b"\n"):
            return size
        nl = data.rfind(b"\n")
        if nl >= 0:
            new_size = start + nl + 1
            break
        pos = start
    else:
        new_size = 0
    log.warning("%s: cutting a torn final line (%d bytes)", path, size - new_size)
    os.ftruncate(fd, new_size)
    return new_size


def read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of a CsvRecord file. A final line without its newline (torn by a crash or
    power cut), and trailing lines with NUL bytes (blocks allocated but never written), are
    dropped: every row returned is one that was written whole."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    lines = data[:end].decode("utf-8", errors="replace").split("\n")[:-1]
    while lines and "\0" in lines[-1]:
        lines.pop()
    parsed = list(csv.reader(lines))
    if not parsed:
        return [], []
    return parsed[0], parsed[1:]
