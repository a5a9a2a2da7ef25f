"""Test tiers (docs/testing.md): every test is `pure` unless it is marked `process` or `rig`.

- pure: in memory (and tmp files): no child process, pty, socket or network session;
  `python -m pytest -m pure` is the quick development run.
- process: starts real processes, ptys, sockets or Zenoh sessions.
- rig: runs usv-hil serve and usv-onboard together on the HIL rig.
- full: the long rig runs, left out of the default (CI) set.
"""

from __future__ import annotations

import pytest

_TIERS = ("process", "rig")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if not any(item.get_closest_marker(tier) for tier in _TIERS):
            item.add_marker(pytest.mark.pure)
