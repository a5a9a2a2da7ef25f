"""Process supervision for `usv-hil rig`: child processes, their CPU, bounded waits, faults.

A :class:`Child` is one process the rig starts (`usv-hil serve`, a `usv-onboard`, the rogue
publisher), with its output appended to a log file. Children die with the rig even when the rig
is SIGKILLed (PR_SET_PDEATHSIG), and :meth:`Child.stop` ends them with SIGTERM, then SIGKILL
after a grace period. Process faults (SIGKILL, SIGSTOP/SIGCONT, restart) are applied through
:func:`apply_process_fault`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

__all__ = ["Child", "apply_process_fault", "wait_for"]

_PR_SET_PDEATHSIG = 1
_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Children must not outlive the rig, even if it is SIGKILLed (Linux prctl)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    """One supervised process; `start` again after `stop` for a restart (same log, CPU summed)."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    _log: IO[bytes] | None = None
    cpu_done_s: float = 0.0  # CPU of earlier incarnations (a restarted process)
    _cpu_now_s: float = 0.0  # the running one's, as last sampled

    def sample_cpu(self) -> None:
        """User + system CPU of the running process, from /proc (Linux)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            self._cpu_now_s = (int(fields[11]) + int(fields[12])) / _CLK_TCK
        except (OSError, IndexError, ValueError):
            pass

    @property
    def cpu_s(self) -> float:
        return self.cpu_done_s + self._cpu_now_s

    def start(self) -> None:
        self.cpu_done_s += self._cpu_now_s
        self._cpu_now_s = 0.0
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent,  # safe: the rig holds no threads or zenoh session
        )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def exit_code(self) -> int | None:
        """The exit status once the process has ended; None while it runs or before a start."""
        return self.proc.poll() if self.proc is not None else None

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(sig)

    def stop(self, grace_s: float = 5.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a stopped process cannot act on SIGTERM
            self.proc.terminate()
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.proc.returncode


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll `predicate` until it holds; TimeoutError naming `what` after timeout_s (wall)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"rig: timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


def apply_process_fault(action: str, child: Child) -> None:
    """kill (SIGKILL), stop (SIGSTOP), cont (SIGCONT) or restart (stop, then start again)."""
    if action == "kill":
        child.signal(signal.SIGKILL)
    elif action == "stop":
        child.signal(signal.SIGSTOP)
    elif action == "cont":
        child.signal(signal.SIGCONT)
    elif action == "restart":
        child.stop(grace_s=0.0)  # a no-op on a process that is already gone
        child.start()
