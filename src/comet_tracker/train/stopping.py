"""How a training run stops before its end: stop signals, and the faults the resume tests inject.

A SIGTERM or SIGINT (a job scheduler, Ctrl-C) does not kill the run: :class:`StopRequest` records
it, the run finishes its step, writes a checkpoint and raises :class:`TrainingInterrupted`, so
``--resume`` loses nothing. A second Ctrl-C stops at once.

The resume tests need real, uncontrolled deaths at known points, which no signal handler may soften:
the environment variable ``COMET_TRAIN_KILL_AT`` (:data:`KILL_ENV`, read by
:meth:`FaultInjection.from_env`) makes the run kill itself (SIGKILL, no clean-up) or send itself
SIGTERM after a given step, or die inside a checkpoint write. It is unset in normal runs.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

__all__ = ["KILL_ENV", "TrainingInterrupted", "StopRequest", "FaultInjection", "kill_now"]

log = logging.getLogger("comet_tracker.train")

# Fault injection for resume tests: "N" kills the process (SIGKILL, no cleanup) right after step N
# (and its checkpoint, if any); "N:checkpoint" kills it inside the checkpoint write of step N, after
# the files are written and before the folder is renamed; "N:term" sends it SIGTERM after step N.
KILL_ENV = "COMET_TRAIN_KILL_AT"


class TrainingInterrupted(Exception):
    """SIGTERM / SIGINT stopped the run after a complete step, which was checkpointed first."""

    def __init__(self, signum: int, step: int, checkpoint: Path) -> None:
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        name = signal.Signals(signum).name
        super().__init__(f"stopped by {name} after step {step}; checkpoint {checkpoint}; rerun with --resume to continue")


class StopRequest:
    """Turns SIGTERM / SIGINT into a request to stop at the next step boundary (a second Ctrl-C stops at once).

    A context manager: the handlers are installed on entry (in the main thread only, where Python
    delivers signals) and the previous ones restored on exit. ``signum`` is the signal received, or None.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        # A signal to the whole process group stops the DataLoader workers too, and torch's SIGCHLD
        # handler would then raise "worker killed" at any point of this step or of its checkpoint.
        # The run is stopping anyway: a dead worker is noticed where a batch is waited for. This comes
        # before the log line, whose Python code is a place where a pending SIGCHLD's handler runs.
        sigchld = getattr(signal, "SIGCHLD", None)
        if sigchld is not None and sigchld not in self._previous:
            self._previous[sigchld] = signal.signal(sigchld, signal.SIG_DFL)
        log.warning("received %s: finishing this step, writing a checkpoint, then stopping", signal.Signals(signum).name)

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():  # signal handlers live there only
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def kill_now() -> None:  # pragma: no cover - the process ends here
    """SIGKILL this process at once (output flushed first, nothing else cleaned up)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


@dataclass(frozen=True)
class FaultInjection:
    """Where ``COMET_TRAIN_KILL_AT`` asks the run to die: after ``step`` (``mode`` ""), inside its
    checkpoint write (``"checkpoint"``), or by a SIGTERM after it (``"term"``); step -1: never."""

    step: int = -1
    mode: str = ""

    @classmethod
    def from_env(cls) -> "FaultInjection":
        """Parse :data:`KILL_ENV` (``N``, ``N:checkpoint`` or ``N:term``); unset or empty: no fault."""
        spec = os.environ.get(KILL_ENV, "").strip()
        if not spec:
            return cls()
        step, _, where = spec.partition(":")
        if where not in ("", "checkpoint", "term"):
            raise ValueError(f"{KILL_ENV}: expected N, N:checkpoint or N:term, got {spec!r}")
        return cls(int(step), where)

    def after_step(self, step: int) -> None:
        """Kill the process, or send it SIGTERM, if this is the step the fault is set for."""
        if step == self.step:
            if self.mode == "":
                kill_now()
            elif self.mode == "term":
                os.kill(os.getpid(), signal.SIGTERM)

    def in_checkpoint(self, step: int) -> Optional[Callable[[Path], None]]:
        """The ``before_rename`` hook of ``save_checkpoint`` that kills the process at this step, or None."""
        if self.mode == "checkpoint" and step == self.step:
            return lambda _tmp: kill_now()
        return None
