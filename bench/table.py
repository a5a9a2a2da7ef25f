"""The benchmarks' figure table: name, value, target; and whether every target was met."""

from __future__ import annotations

Target = tuple[str, float] | None  # ("<=", 2.0) or (">=", 10.0)
Row = tuple[str, float | None, Target]


def print_table(rows: list[Row]) -> bool:
    """Print the figures; a missing value fails its target."""
    ok = True
    width = max(len(r[0]) for r in rows)
    print(f"{'figure':<{width}}  {'value':>9}  target")
    for name, value, target in rows:
        shown = "n/a" if value is None else f"{value:9.2f}"
        goal = "" if target is None else f"{target[0]} {target[1]:g}"
        if target is not None:
            ok &= value is not None and (
                value <= target[1] if target[0] == "<=" else value >= target[1]
            )
        print(f"{name:<{width}}  {shown:>9}  {goal}")
    return ok
