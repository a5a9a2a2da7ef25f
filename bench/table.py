"""The benchmarks' figure table: name, value, target; and whether every target was met."""

from __future__ import annotations

import json
import math
from pathlib import Path

Target = tuple[str, float] | None  # ("<=", 2.0) or (">=", 10.0)
Row = tuple[str, float | None, Target]


def met(value: float | None, target: Target) -> bool | None:
    """Whether a figure meets its target (None: no target); a missing value fails it."""
    if target is None:
        return None
    if value is None:
        return False
    return value <= target[1] if target[0] == "<=" else value >= target[1]


def print_table(rows: list[Row]) -> bool:
    """Print the figures; a missing value fails its target."""
    ok = True
    width = max(len(r[0]) for r in rows)
    print(f"{'figure':<{width}}  {'value':>9}  target")
    for name, value, target in rows:
        shown = "n/a" if value is None else f"{value:9.2f}"
        goal = "" if target is None else f"{target[0]} {target[1]:g}"
        ok &= met(value, target) is not False
        print(f"{name:<{width}}  {shown:>9}  {goal}")
    return ok


def write_json(
    path: str | Path, bench: str, rows: list[Row], ok: bool, extra: dict[str, object] | None = None
) -> None:
    """The same figures as JSON (`--json PATH`), for `python -m hil.report collect`."""
    doc = {
        "bench": bench,
        "rows": [
            {
                "figure": name.strip(),
                "value": value if value is None or math.isfinite(value) else None,
                "target": None if target is None else [target[0], target[1]],
                "met": met(value, target),
            }
            for name, value, target in rows
        ],
        "targets_met": ok,
        **(extra or {}),
    }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")


def report(
    bench: str,
    rows: list[Row],
    json_path: str | Path | None = None,
    extra: dict[str, object] | None = None,
    notes: tuple[str, ...] = (),
) -> int:
    """A benchmark's ending: the table, its `notes` lines, the verdict, the JSON when asked
    (`--json PATH`); the exit code, 0 when every target is met."""
    ok = print_table(rows)
    for line in notes:
        print(line)
    print("targets met" if ok else "TARGETS MISSED")
    if json_path:
        write_json(json_path, bench, rows, ok, extra)
    return 0 if ok else 1
