"""select stays correct in processes forked after a large select (no thread pool to inherit)."""

from __future__ import annotations

import multiprocessing
import os
import time
import warnings

import pytest

import graspsel
from graspsel.examples import collar_example

# At least 8192 outer pixels: the size at which the core used to start rayon's global pool,
# whose threads a forked child does not have.
LARGE = collar_example((750, 750))


def _pixels(_: int = 0) -> list[tuple[str, int, int]]:
    return [(g.side, *g.pixel) for g in graspsel.select(LARGE.mask, LARGE.depth)]


def test_the_large_collar_is_large():
    assert graspsel.select_report(LARGE.mask, LARGE.depth).n_outer >= 8192


@pytest.mark.skipif(not hasattr(os, "fork"), reason="os.fork is POSIX-only")
def test_multiprocessing_fork_children_select_after_the_parent():
    want = _pixels()
    ctx = multiprocessing.get_context("fork")
    with warnings.catch_warnings():
        # Python 3.12+ warns about fork in a multi-threaded process; this one forks on purpose.
        warnings.simplefilter("ignore", DeprecationWarning)
        with ctx.Pool(2) as pool:
            got = pool.map_async(_pixels, range(4)).get(timeout=60)
    assert got == [want] * 4


@pytest.mark.skipif(not hasattr(os, "fork"), reason="os.fork is POSIX-only")
def test_os_fork_child_selects_then_parent_still_selects():
    want = _pixels()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: exit status 0 only when both selects agree with the parent's
        ok = False
        try:
            ok = _pixels() == want and _pixels() == want
        finally:
            os._exit(0 if ok else 1)
    deadline = time.monotonic() + 60
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("the forked child hung in select")
        time.sleep(0.05)
    assert os.waitstatus_to_exitcode(status) == 0
    assert _pixels() == want
