"""The helper process: same results as in this process, and a fallback when it fails."""

from __future__ import annotations

import os

import numpy as np
import pytest

from dvf_geo.engine import beside
from dvf_geo.errors import InputError, ResourceError

needs_two = pytest.mark.skipif(not beside._two_free(), reason="the helper needs two cores")


def _where(parent: int, x: np.ndarray) -> tuple[bool, np.ndarray]:
    return os.getpid() != parent, x * 2


def _die_unless(parent: int) -> str:
    if os.getpid() != parent:
        os._exit(3)                          # the helper is killed mid-call
    return "here"


def _fail(parent: int) -> None:
    raise InputError("bad tile", "tile.laz")


@needs_two
def test_helper_computes_beside_this_process_and_falls_back_when_killed():
    beside.enable(True)
    x = np.arange(10.0)
    away, y = beside.Beside(_where, os.getpid(), x).result()
    assert away and np.array_equal(y, x * 2)
    # a killed helper: the call is computed here, the next one starts a new helper
    assert beside.Beside(_die_unless, os.getpid()).result() == "here"
    away, _ = beside.Beside(_where, os.getpid(), x).result()
    assert away
    # an error in the helper is raised here, and the helper lives on
    with pytest.raises(InputError, match="bad tile"):
        beside.Beside(_fail, os.getpid()).result()
    assert beside.Beside(_where, os.getpid(), x).result()[0]


def test_disabled_helper_computes_here():
    beside.enable(False)
    try:
        away, y = beside.Beside(_where, os.getpid(), np.ones(3)).result()
    finally:
        beside.enable(True)
    assert not away and np.array_equal(y, np.full(3, 2.0))


@needs_two
def test_tile_is_the_same_with_and_without_the_helper(tiny_scene):
    from dvf_geo.config import RunConfig
    from dvf_geo.engine import estimate_tile
    from dvf_geo.io import read_points

    src = read_points(tiny_scene / "source.laz").xyz
    tgt = read_points(tiny_scene / "target.laz").xyz
    cfg = RunConfig(max_displacement=5.0)
    with_helper = estimate_tile(src, tgt, cfg)
    beside.enable(False)
    try:
        alone = estimate_tile(src, tgt, cfg)
    finally:
        beside.enable(True)
    for field in ("displacement", "level", "patch", "covariance", "normal_distance"):
        np.testing.assert_array_equal(getattr(with_helper, field), getattr(alone, field))
    assert with_helper.stats["level2"] == alone.stats["level2"]


@needs_two
def test_abandoned_call_does_not_block_the_next():
    beside.enable(True)
    pending = beside.Beside(_where, os.getpid(), np.ones(2))
    del pending                     # an error in between: its answer is never read
    away, y = beside.Beside(_where, os.getpid(), np.ones(2)).result()
    assert away and np.array_equal(y, np.full(2, 2.0))


def _nested(parent: int) -> tuple[bool, bool]:
    """Where a call runs, and whether a Beside inside it went to a helper of its own."""
    inner = beside.Beside(_where, os.getpid(), np.ones(1))
    return os.getpid() != parent, inner.remote


def _sleep(seconds: float) -> None:
    import time

    time.sleep(seconds)


@needs_two
def test_the_helper_starts_no_helper_and_an_abandoned_call_stops():
    import time

    beside.enable(True)
    assert beside.Beside(_nested, os.getpid()).result() == (True, False)
    busy = beside.Beside(_sleep, 60.0)
    assert busy.remote and not beside.Beside(_where, os.getpid(), np.ones(1)).remote
    pid = beside.helper_pid()
    t0 = time.perf_counter()
    busy.abandon()                             # killed now, not after its minute
    assert time.perf_counter() - t0 < 5 and beside.helper_pid() is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert beside.Beside(_where, os.getpid(), np.ones(1)).result()[0]


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, exited but not reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@needs_two
@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_a_helper_whose_caller_is_killed_mid_call_ends():
    import subprocess
    import sys
    import time

    code = ("import time; from dvf_geo.engine import beside; "
            "b = beside.Beside(time.sleep, 120.0); print(beside.helper_pid(), flush=True); "
            "time.sleep(120.0)")
    caller = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              env=os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)})
    pid = int(caller.stdout.readline())
    assert _running(pid)
    caller.kill()
    caller.wait()
    deadline = time.monotonic() + 10
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _running(pid)


@needs_two
def test_a_process_that_used_the_helper_exits_without_leaving_it():
    import subprocess
    import sys

    code = ("import os; from dvf_geo.engine import beside; "
            "print(beside.Beside(os.getpid).result() != os.getpid())")
    done = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True,
                          text=True, env=os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)},
                          timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "True"
    assert "ResourceWarning" not in done.stderr


@needs_two
def test_a_released_helper_ends_and_the_next_call_starts_a_new_one():
    beside.enable(True)
    assert beside.Beside(_where, os.getpid(), np.ones(1)).result()[0]
    first = beside.helper_pid()
    beside.release()
    assert beside.helper_pid() is None and not _running(first)
    assert beside.Beside(_where, os.getpid(), np.ones(1)).result()[0]
    assert beside.helper_pid() not in (None, first)


def test_arguments_that_do_not_pickle_are_computed_here():
    import threading

    beside.enable(True)
    lock = threading.Lock()                # cannot be pickled
    assert beside.Beside(_holds, os.getpid(), lock).result() == (False, True)


def _holds(parent: int, lock) -> tuple[bool, bool]:
    return os.getpid() != parent, lock is not None


def _square_away(x, pause: float):
    """An item of the lanes' tests in the helper: its square and where it ran."""
    import time

    time.sleep(pause)
    if x == "no room":
        raise ResourceError("does not fit its half of the budget")
    if x == "bad":
        raise InputError("bad item", "item.laz")
    return x * x, os.getpid()


class _Stop(Exception):
    pass


def _lanes(items, pause_here: float, pause_away: float, fail_here=None):
    import threading

    here_done, away_done, threads = [], {}, set()

    def here(x):
        import time

        threads.add(threading.get_ident())
        if x == fail_here:
            raise _Stop()
        if x == "no room":
            raise ResourceError("does not fit its half of the budget")
        time.sleep(pause_here)
        here_done.append(x)

    left, remote = beside.in_two_lanes(
        list(items), here, lambda x: beside.Beside(_square_away, x, pause_away),
        lambda x, answer: away_done.__setitem__(x, answer))
    assert threads <= {threading.get_ident()}
    return left, remote, here_done, away_done


@needs_two
def test_two_lanes_take_the_next_item_as_each_finishes():
    """The lane in the helper (fast items) takes more of them than this process's (slow
    ones); every item is done once, in one of them; what does not fit its share is left."""
    beside.enable(True)
    left, remote, here_done, away_done = _lanes(range(10), 0.6, 0.05)
    assert left == [] and remote
    assert sorted(here_done + list(away_done)) == list(range(10))
    assert len(away_done) > len(here_done) >= 1
    assert all(sq == x * x and pid != os.getpid() for x, (sq, pid) in away_done.items())
    left, *_ = _lanes([1, "no room", 2, "no room", 3], 0.3, 0.3)
    assert left == ["no room", "no room"]
    assert beside.helper() is not None          # the reservation ended with the lanes


@needs_two
def test_an_error_in_either_lane_stops_both():
    import time

    beside.enable(True)
    with pytest.raises(InputError, match="bad item"):
        _lanes(["bad"] * 4, 0.5, 0.0)
    t0 = time.perf_counter()
    with pytest.raises(_Stop):                   # this lane's error: the helper's item killed
        _lanes([0, 1, 2], 0.0, 60.0, fail_here=1)
    assert time.perf_counter() - t0 < 20 and beside.helper_pid() is None


def test_without_a_helper_one_lane_does_everything():
    with beside.allowed(False):
        left, remote, here_done, away_done = _lanes(range(4), 0.0, 0.0)
    assert left == [] and not remote and sorted(here_done) == [0, 1, 2, 3] and not away_done


@needs_two
def test_a_result_that_may_not_fall_back_says_so():
    beside.enable(True)
    with pytest.raises(beside.Abandoned):
        beside.Beside(_die_unless, os.getpid()).result(fallback=False)
    pending = beside.Beside(_sleep, 60.0)
    pending.abandon()
    with pytest.raises(beside.Abandoned):
        pending.result()
