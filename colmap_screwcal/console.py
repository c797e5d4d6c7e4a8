"""Console output of the pipeline: one line per stage with its time, warnings on stderr.

The only module that prints. Warnings reach the user once, here: a calibration that is not trusted is
reported on stderr even when quiet (``-q``).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Any, Callable

__all__ = ["Console", "quiet_pycolmap"]


def quiet_pycolmap() -> None:
    """glog of pycolmap to stderr, warnings and errors only: called once, by the entry points (CLI, run)."""
    import pycolmap

    pycolmap.logging.logtostderr = True
    pycolmap.logging.minloglevel = 2


class Console:
    """Stage timer and printer.

    Args:
        verbosity: 0 quiet (errors and the warnings flagged ``always`` only), 1 normal, 2 verbose.
    """

    def __init__(self, verbosity: int = 1):
        self.verbosity = int(verbosity)
        self.timings: dict[str, float] = {}

    def say(self, msg: str, level: int = 1) -> None:
        if self.verbosity >= level:
            print(msg, flush=True)

    def warn(self, msg: str, *, always: bool = False) -> None:
        """One warning line on stderr (also under ``-q`` when ``always``)."""
        if always or self.verbosity >= 1:
            print(f"warning: {' '.join(str(msg).split())}", file=sys.stderr, flush=True)

    def stage(self, name: str, fn: Callable[[], Any], describe: Callable[[Any], Any] | None = None,
              long: bool = False) -> Any:
        """Run ``fn``, add its time to ``timings[name]`` and print ``[name] description  t s``."""
        t0 = time.perf_counter()
        stop = threading.Event()
        thread = self._ticker(name, stop) if long else None
        try:
            value = fn()
        finally:
            stop.set()
            if thread is not None:
                thread.join()
        dt = time.perf_counter() - t0
        self.timings[name] = self.timings.get(name, 0.0) + dt
        lines = describe(value) if describe else ""
        for line in ([lines] if isinstance(lines, str) else lines):
            self.say(f"[{name}] {line}  {dt:.1f} s".replace("]   ", "] "))
        return value

    def background(self, name: str, fn: Callable[[], Any]) -> "BackgroundStage":
        """Start ``fn`` in a thread, for work that may overlap a stage which releases the GIL (pycolmap's
        mapping does); :meth:`BackgroundStage.join` waits for it, prints its line and books the WAIT under
        ``timings[name]`` (what it adds to the pipeline) and its own duration under ``timings[name + "_thread"]``."""
        return BackgroundStage(self, name, fn)

    def _ticker(self, name: str, stop: threading.Event):
        """A tqdm elapsed-time line for long stages, on a terminal only."""
        if self.verbosity < 1 or not sys.stderr.isatty():
            return None
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover
            return None
        bar = tqdm(desc=f"[{name}]", bar_format="{desc} {elapsed}", leave=False, file=sys.stderr)

        def tick():
            while not stop.wait(0.5):
                bar.refresh()
            bar.close()

        thread = threading.Thread(target=tick, daemon=True)
        thread.start()
        return thread


def _lowest_priority() -> None:
    """Give the calling thread the lowest CPU priority (Linux: a thread's own nice value; elsewhere nothing)."""
    if hasattr(os, "setpriority") and sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except OSError:  # not permitted (some containers): the thread keeps the process's priority
            pass


class BackgroundStage:
    """A stage running in a thread (see :meth:`Console.background`); its exception is raised by :meth:`join`."""

    def __init__(self, console: Console, name: str, fn: Callable[[], Any]):
        self.console, self.name = console, name
        self._value: Any = None
        self._error: BaseException | None = None
        self._seconds = 0.0

        def work():
            t0 = time.perf_counter()
            _lowest_priority()  # it fills the cores the stage it overlaps leaves idle, instead of slowing it
            try:
                self._value = fn()
            except BaseException as exc:  # re-raised in the caller's thread by join()
                self._error = exc
            finally:
                self._seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=work, name=f"screwcal-{name}", daemon=True)
        self._thread.start()

    def finish(self) -> None:
        """Wait for the work and drop its value and error (the caller is failing for another reason)."""
        self._thread.join()

    def join(self, describe: Callable[[Any], Any] | None = None) -> Any:
        """Wait for the work; its value, or its exception raised here."""
        def wait():
            self._thread.join()
            self.console.timings[self.name + "_thread"] = self._seconds
            if self._error is not None:
                raise self._error
            return self._value

        return self.console.stage(self.name, wait, describe)
