"""Run directories, the size cap, and the crash-safe CSV (including a real SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import pytest

from onboard.io.records import (
    CsvRecord,
    fsync_dir,
    list_runs,
    new_run_dir,
    prune_runs,
    read_rows,
)

REPO = Path(__file__).resolve().parents[1]
T0 = datetime(2025, 6, 1, 12, 0, 0, tzinfo=UTC)


def make_run(root: Path, boat: str, when: datetime, pid: int, size: int) -> Path:
    run = new_run_dir(root, boat, when, pid)
    (run / "state.csv").write_bytes(b"x" * size)
    return run


def test_new_run_dir_name_and_uniqueness(tmp_path: Path) -> None:
    a = new_run_dir(tmp_path / "records", "usv1", T0, 4242)
    assert a == tmp_path / "records" / "usv1-20250601T120000Z-4242"
    assert a.is_dir()
    b = new_run_dir(tmp_path / "records", "usv1", T0, 4242)  # same second, same pid
    assert b.name == "usv1-20250601T120000Z-4242.1"
    # Another time zone names the same UTC instant.
    east = T0.astimezone(timezone(timedelta(hours=8)))
    assert new_run_dir(tmp_path, "usv2", east, 7).name == "usv2-20250601T120000Z-7"
    d = new_run_dir(tmp_path, "usv3")
    assert d.name.endswith(f"-{os.getpid()}")


@pytest.mark.parametrize("bad", ["", "a/b", ".hidden"])
def test_new_run_dir_rejects_bad_boat_ids(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ValueError):
        new_run_dir(tmp_path, bad, T0, 1)


def test_new_run_dir_rejects_naive_time(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="timezone"):
        new_run_dir(tmp_path, "usv1", datetime(2025, 1, 1), 1)


def test_runs_sort_by_name_time_then_mtime(tmp_path: Path) -> None:
    late = make_run(tmp_path, "usv1", T0 + timedelta(hours=1), 10, 1)
    early_b = make_run(tmp_path, "usv2", T0, 99, 1)
    early_a = make_run(tmp_path, "usv1", T0, 100, 1)
    os.utime(early_b, (1e9, 1e9))  # same name time: mtime decides
    os.utime(early_a, (2e9, 2e9))
    (tmp_path / "notes.txt").write_text("operator's own file")
    (tmp_path / "not-a-run").mkdir()
    assert list_runs(tmp_path) == [early_b, early_a, late]


def test_prune_removes_oldest_until_under_cap(tmp_path: Path) -> None:
    runs = [make_run(tmp_path, "usv1", T0 + timedelta(minutes=k), 100 + k, 1000) for k in range(5)]
    (tmp_path / "notes.txt").write_bytes(b"y" * 10_000)  # not a run: neither counted nor removed
    removed = prune_runs(tmp_path, cap_bytes=2500, keep=runs[-1])
    assert removed == runs[:3]
    assert list_runs(tmp_path) == runs[3:]
    assert (tmp_path / "notes.txt").exists()
    assert prune_runs(tmp_path, cap_bytes=2500, keep=runs[-1]) == []  # already under the cap


def test_prune_never_removes_the_current_run(tmp_path: Path) -> None:
    old = make_run(tmp_path, "usv1", T0, 1, 5000)
    current = make_run(tmp_path, "usv1", T0 + timedelta(days=1), 2, 5000)
    newer = make_run(tmp_path, "usv1", T0 + timedelta(days=2), 3, 5000)
    # `keep` as a different spelling of the same directory still counts as the current run.
    removed = prune_runs(tmp_path, cap_bytes=0, keep=tmp_path / "." / current.name)
    assert removed == [old, newer]
    assert list_runs(tmp_path) == [current]


def test_prune_counts_nested_files(tmp_path: Path) -> None:
    a = make_run(tmp_path, "usv1", T0, 1, 100)
    (a / "sub").mkdir()
    (a / "sub" / "big.tlog").write_bytes(b"z" * 900)
    b = make_run(tmp_path, "usv1", T0 + timedelta(seconds=1), 2, 100)
    assert prune_runs(tmp_path, cap_bytes=1000) == [a]  # 1000 + 100 > 1000
    assert prune_runs(tmp_path, cap_bytes=100) == []
    assert list_runs(tmp_path) == [b]


def test_prune_goes_on_past_a_run_it_cannot_delete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    stuck = make_run(tmp_path, "usv1", T0, 1, 1000)
    (stuck / "owned-by-someone-else").write_bytes(b"s" * 500)
    other = make_run(tmp_path, "usv1", T0 + timedelta(seconds=1), 2, 1000)
    current = make_run(tmp_path, "usv1", T0 + timedelta(seconds=2), 3, 1000)
    real_unlink = os.unlink

    def unlink(path: str, *args: object, **kwargs: object) -> None:
        # Permission bits do not stop root (CI runs as root), so refuse like a foreign file.
        if os.path.basename(path) == "owned-by-someone-else":
            raise PermissionError(13, "Permission denied", path)
        real_unlink(path, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "unlink", unlink)
    # stuck: its state.csv goes (1000 bytes), the rest stays; then `other` must go too.
    assert prune_runs(tmp_path, cap_bytes=1600, keep=current) == [other]
    assert list_runs(tmp_path) == [stuck, current]
    assert [p.name for p in stuck.iterdir()] == ["owned-by-someone-else"]
    assert "could not be removed" in caplog.text


def test_prune_tolerates_a_run_deleted_meanwhile(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    a = make_run(tmp_path, "usv1", T0, 1, 1000)
    b = make_run(tmp_path, "usv1", T0 + timedelta(seconds=1), 2, 1000)
    c = make_run(tmp_path, "usv1", T0 + timedelta(seconds=2), 3, 1000)
    import onboard.io.records as records

    real = records._tree_size

    def racing_size(path: Path) -> int:
        size = real(path)
        if path == a:  # another process prunes `a` right after we measured it
            for f in a.iterdir():
                f.unlink()
            a.rmdir()
        return size

    monkeypatch.setattr(records, "_tree_size", racing_size)
    assert prune_runs(tmp_path, cap_bytes=1000, keep=c) == [a, b]
    assert list_runs(tmp_path) == [c]


def test_prune_of_a_missing_root_is_empty(tmp_path: Path) -> None:
    assert prune_runs(tmp_path / "nope", cap_bytes=0) == []


def test_fsync_dir(tmp_path: Path) -> None:
    fsync_dir(tmp_path)
    (tmp_path / "f").write_text("")
    with pytest.raises(NotADirectoryError):
        fsync_dir(tmp_path / "f")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def on_disk(path: Path) -> list[list[str]]:
    return read_rows(path)[1]


def test_csv_record_flushes_at_most_every_interval(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "state.csv"
    rec = CsvRecord(path, ["t_s", "x"], flush_interval_s=0.5, clock=clock, background_fsync=False)
    assert path.read_text() == "t_s,x\n"  # the header is on disk at once
    rec.row([0.0, 1])  # sets the time base
    clock.t = 0.25
    rec.row([0.25, 2])
    assert on_disk(path) == []  # buffered
    clock.t = 0.5
    rec.row([0.5, 3])
    assert on_disk(path) == [["0.0", "1"], ["0.25", "2"], ["0.5", "3"]]
    clock.t = 0.75
    rec.row([0.75, 4])
    assert len(on_disk(path)) == 3
    rec.row([1.0, 5], now_s=1.0)  # a time passed in wins over the clock
    assert len(on_disk(path)) == 5
    rec.row([1.1, 6], now_s=1.1)
    rec.close()
    rec.close()  # idempotent
    assert read_rows(path) == (["t_s", "x"], [[f"{t}", f"{k + 1}"] for k, t in enumerate(
        [0.0, 0.25, 0.5, 0.75, 1.0, 1.1])])  # fmt: skip


def test_csv_record_background_fsync_and_context_manager(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    with CsvRecord(path, ["a", "b"], flush_interval_s=0.0) as rec:
        for k in range(100):
            rec.row([k, "x,y"])  # a comma is quoted, still one line
    header, rows = read_rows(path)
    assert header == ["a", "b"] and rows == [[str(k), "x,y"] for k in range(100)]


def test_reopen_appends_after_cutting_a_torn_line(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    path.write_bytes(b"a,b\n1,2\n3,4\n5,")  # a crash tore the last row
    assert read_rows(path) == (["a", "b"], [["1", "2"], ["3", "4"]])
    with CsvRecord(path, ["a", "b"]) as rec:
        rec.row([6, 7])
    assert path.read_bytes() == b"a,b\n1,2\n3,4\n6,7\n"  # no second header, no torn row


def test_reopen_of_a_file_torn_inside_the_header(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    path.write_bytes(b"a,")
    with CsvRecord(path, ["a", "b"]) as rec:
        rec.row([1, 2])
    assert path.read_bytes() == b"a,b\n1,2\n"


def test_read_rows_drops_a_zero_filled_tail(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    path.write_bytes(b"a,b\n1,2\n\0\0\0\0\n\0\0")
    assert read_rows(path) == (["a", "b"], [["1", "2"]])
    (tmp_path / "empty.csv").write_bytes(b"")
    assert read_rows(tmp_path / "empty.csv") == ([], [])


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from onboard.io.records import CsvRecord

    FLUSH_S = float(sys.argv[2])
    rec = CsvRecord(Path(sys.argv[1]), ["seq", "t_s", "payload"], flush_interval_s=FLUSH_S)
    out = sys.stdout
    seq = 0
    while True:  # a 100 Hz loop until SIGKILL
        t = time.monotonic()
        rec.row([seq, repr(t), "p" * 200], now_s=t)
        out.write(f"{seq} {t!r}\\n")  # after row() returned: what the writer believes it wrote
        out.flush()
        seq += 1
        time.sleep(0.01)
    """
)


@pytest.mark.process
def test_sigkill_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "state.csv"
    flush_s = 0.2
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), str(flush_s)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    reported: list[tuple[int, float]] = []
    try:
        for line in child.stdout:  # wait until it has written for more than 5 intervals
            seq, t = line.split()
            reported.append((int(seq), float(t)))
            if reported[-1][1] - reported[0][1] > 5.5 * flush_s:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        rest, _ = child.communicate(timeout=30)
    for line in rest.split("\n")[:-1]:  # reported before the kill, read after it
        seq, t = line.split()
        reported.append((int(seq), float(t)))
    assert child.returncode == -signal.SIGKILL

    header, rows = read_rows(path)
    assert header == ["seq", "t_s", "payload"]
    # Every row present is whole and in order: 0, 1, 2, ... with no gap and no damage.
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    assert all(len(r) == 3 and r[2] == "p" * 200 for r in rows)
    times = {seq: t for seq, t in reported}
    assert all(float(r[1]) == times[int(r[0])] for r in rows)
    # Everything written a flush interval or more before the last row() call is there.
    t_last = reported[-1][1]
    must_have = [seq for seq, t in reported if t <= t_last - flush_s]
    assert len(must_have) > 20
    assert len(rows) > must_have[-1]
    # ...and what is missing is less than an interval's worth (plus one row).
    assert all(t > t_last - flush_s - 0.05 for seq, t in reported if seq >= len(rows))
