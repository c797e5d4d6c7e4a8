"""colmap_screwcal.console: stage timing and the background stage the figure runs in while the mapper works."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from colmap_screwcal.console import Console
from colmap_screwcal.errors import ScrewcalError


def test_background_stage_overlaps_and_books_only_the_wait(capsys):
    con = Console(verbosity=1)
    started = threading.Event()

    def work():
        started.set()
        time.sleep(0.3)
        return ["a.png"]

    job = con.background("figure", work)
    assert started.wait(5)
    time.sleep(0.4)  # the caller's own work (the mapping) outlasts the background one
    assert job.join(lambda ps: ", ".join(ps)) == ["a.png"]
    assert con.timings["figure"] < 0.1 <= 0.25 < con.timings["figure_thread"]
    assert "[figure] a.png" in capsys.readouterr().out


def test_background_stage_raises_its_error_in_the_caller():
    con = Console(verbosity=0)

    def fail():
        raise ScrewcalError("cannot write the figure")

    job = con.background("figure", fail)
    with pytest.raises(ScrewcalError, match="cannot write the figure"):
        job.join()
    assert "figure_thread" in con.timings


def test_background_stage_finish_waits_and_drops_the_error():
    con = Console(verbosity=0)
    done = threading.Event()

    def slow_fail():
        time.sleep(0.2)
        done.set()
        raise ScrewcalError("ignored")

    job = con.background("figure", slow_fail)
    job.finish()  # returns only once the work has ended, raising nothing
    assert done.is_set() and "figure" not in con.timings


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_background_stage_runs_at_the_lowest_priority():
    import os
    import threading

    con = Console(0)
    job = con.background("figure", lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
    assert job.join() == 19
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) < 19  # the caller's thread unchanged
