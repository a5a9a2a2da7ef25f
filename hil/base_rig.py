"""`usv-base` beside the rig (a scenario's `base:` section, :mod:`hil.basespec`): started on the
rig's clock and the fleet's Zenoh network, driven through its HTTP API at simulated times as an
operator's page would, killed and restarted when the scenario says; its view of the answers goes
into metrics.json (`base`), each boat's switch times come from the boats' own STATUSTEXT.
"""

from __future__ import annotations

import json
import re
import signal
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from hil.basespec import BaseSpec
from hil.procs import Child, wait_for

_SWITCH = re.compile(r"USV fleet mission (\d+) in force")


def http_json(url: str, body: dict[str, Any] | None = None, timeout_s: float = 5.0) -> Any:
    """GET (body None) or POST JSON; the decoded answer, also for an HTTP error's body."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:
            return json.loads(resp.read().decode())
    except urllib.error.HTTPError as exc:
        return {"http_status": exc.code, **json.loads(exc.read().decode() or "{}")}


class BaseRun:
    """One usv-base process for a rig run, and the schedule of the operator's actions."""

    def __init__(
        self,
        spec: BaseSpec,
        fleet_file: Path,
        out_dir: Path,
        clock_path: Path,
        connect: list[str],
        speed_factor: float,
        port: int,
        keys_dir: Path | None = None,
    ) -> None:
        """`keys_dir`: the base's own key directory on a secure fleet (usv-base --keys)."""
        self.spec = spec
        self.url = f"http://127.0.0.1:{port}"
        argv = [
            sys.executable, "-m", "base.cli", "--fleet", str(fleet_file),
            "--listen", f"127.0.0.1:{port}", "--id", spec.id, "--clock", str(clock_path),
            "--speed", str(speed_factor), "--zenoh-connect", ",".join(connect),
            *(["--tiles", spec.tiles_url] if spec.tiles_url else []),
            *(["--keys", str(keys_dir)] if keys_dir is not None else []),
        ]  # fmt: skip
        self.child = Child("base", argv, out_dir / "base.log")
        self.actions: list[dict[str, Any]] = []
        self._next = 0
        self._faults = sorted(spec.process_faults, key=lambda f: f.at_s)
        self.events: list[dict[str, Any]] = []

    def start(self) -> None:
        self.child.start()
        self._wait_up()

    def _wait_up(self) -> None:
        def up() -> bool:
            try:
                http_json(f"{self.url}/api/state", timeout_s=1.0)
            except (OSError, ValueError):
                return False
            return True

        wait_for(up, 30.0, "usv-base's HTTP API")

    def poll(self, now_s: float) -> None:
        """Everything due at this simulated time: process faults, then actions."""
        while self._faults and now_s >= self._faults[0].at_s:
            fault = self._faults.pop(0)
            self.events.append({"t_s": now_s, "base": fault.action})
            if fault.action == "kill":
                self.child.signal(signal.SIGKILL)
                if self.child.proc is not None:
                    self.child.proc.wait(timeout=10.0)
            else:
                self.child.start()
                self._wait_up()
        actions = self.spec.actions
        while self._next < len(actions) and now_s >= actions[self._next].at_s:
            action = actions[self._next]
            label = self.spec.labels[self._next]
            self._next += 1
            if action.mission is not None:
                body = {**action.mission, "validate": action.validate}
                answer = self._post("/api/mission", body)
                key = f"mission {answer.get('mission_id')}" if isinstance(answer, dict) else ""
            else:
                answer = self._post("/api/command", {"command": action.command})
                key = f"command {answer.get('command_id')}" if isinstance(answer, dict) else ""
            self.actions.append(
                {"label": label, "sent_at_s": now_s, "answer": answer, "key": key, "acks": None}
            )
        # The answers as the base heard them, taken when the window after each action ends (a
        # restarted base knows only what it heard since).
        for entry in self.actions:
            if entry["acks"] is None and now_s >= entry["sent_at_s"] + self.spec.ack_window_s:
                state = self.state()
                acks = state.get("acks", {}) if isinstance(state, dict) else {}
                entry["acks"] = acks.get(entry["key"], {}).get("answers", {})

    def _post(self, path: str, body: dict[str, Any]) -> Any:
        try:
            return http_json(f"{self.url}{path}", body)
        except (OSError, ValueError) as exc:  # the base is down: an operator's page would say so
            return {"error": str(exc)}

    def state(self) -> Any:
        try:
            return http_json(f"{self.url}/api/state")
        except (OSError, ValueError):
            return None

    def stop(self) -> int | None:
        return self.child.stop() if self.child.alive() else None


def switch_times(statustext_log: Path) -> dict[str, float]:
    """When a boat said each fleet mission was in force (simulated s, = fleet time in the rig)."""
    out: dict[str, float] = {}
    if not statustext_log.exists():
        return out
    for line in statustext_log.read_text(errors="replace").splitlines()[1:]:
        parts = line.split("\t")
        if len(parts) == 4 and (m := _SWITCH.search(parts[3])) is not None:
            out.setdefault(m.group(1), float(parts[0]))
    return out
