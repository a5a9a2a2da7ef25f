"""Reading the files a boat's configuration names: YAML, QGroundControl .plan (docs/design.md §2).

The core parses text and validates; this module is where the bytes come from disk.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypeVar

from onboard.core.fence import AllowedArea, FenceConfig, FenceError, PlanZones, build_area
from onboard.core.fence import parse_plan_zones as _parse_plan_zones
from onboard.core.geo import LocalFrame
from onboard.core.schema import ConfigError, build, load_yaml_text

T = TypeVar("T")


def load_yaml_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a YAML file that must hold a mapping; every failure is a ConfigError."""
    source = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise ConfigError(source, "", "file not found") from e
    except (OSError, UnicodeDecodeError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise ConfigError(source, "", f"cannot read file: {reason}") from e
    return load_yaml_text(text, source)


def load(cls: type[T], path: str | os.PathLike[str]) -> T:
    """Shorthand for ``build(cls, load_yaml_file(path), str(path))``."""
    return build(cls, load_yaml_file(path), os.fspath(path))


def load_plan_zones(path: Path) -> PlanZones:
    """The geoFence zones of a QGroundControl .plan file."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FenceError(f"cannot read QGC plan {str(path)!r}: {exc}") from exc
    return _parse_plan_zones(text, str(path))


def build_fence_area(cfg: FenceConfig, frame: LocalFrame, base_dir: Path) -> AllowedArea:
    """The allowed area of a fence config, its plan file (relative to base_dir) read first."""
    plan = load_plan_zones((base_dir / cfg.plan_file).resolve()) if cfg.plan_file else None
    return build_area(cfg, frame, plan)
