"""Work beside the tile's own: one helper process that takes a share of a tile's stages.

Most of a tile's stages are numpy and Python on one core; a second process prepares the
target epoch while this one prepares the source's, computes the coarser partition
levels while this one computes the finest, and estimates one of a series' pairs while this
one estimates another, so both cores work. The helper is used only where the process may
use two cores and is not itself one of several Dask workers (they already keep the cores
busy). Its results are exactly those of the same call in this process, which is where the
work falls back to when the helper cannot run it (disabled, killed, out of memory).

The helper is a plain Python child (:data:`_BOOT`) that reads pickled calls from its
standard input and writes their results to its standard output: unlike
multiprocessing's children it never imports the caller's main module, so a script without
an ``if __name__ == "__main__"`` guard is not run twice. It ends when its caller does, also
in the middle of a call, and starts no helper of its own.
"""

from __future__ import annotations

import atexit
import os
import pickle
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from typing import Callable

from ..errors import ResourceError
from ..parallel import two_free as _two_free

_BOOT = ("import pickle, sys; sys.path[:], parent = pickle.load(sys.stdin.buffer); "
         "from dvf_geo.engine.beside import _serve; _serve(parent)")
#: The interpreter can start the helper (not an application embedding Python).
_PYTHON = re.compile(r"python[0-9.]*(\.exe)?", re.IGNORECASE)
#: How often the helper looks whether its caller is still there (seconds).
WATCH_SECONDS = 0.2
_HELPER: _Helper | None = None
_ENABLED = True
#: The thread the helper is reserved for (:func:`reserved`), None: any thread's.
_OWNER: int | None = None


def enable(on: bool) -> None:
    """Allow (default) or forbid the helper process (the tests compare both)."""
    global _ENABLED
    _ENABLED = bool(on)
    if not on and not _reserved_elsewhere():       # not another thread's call
        _discard()


@contextmanager
def allowed(on: bool):
    """Within the block, the helper is allowed (as before) or forbidden (``on`` False:
    the run's memory budget has no room for it)."""
    before = _ENABLED
    enable(before and on)
    try:
        yield
    finally:
        enable(before)


@contextmanager
def reserved():
    """Within the block, the helper takes only this thread's calls: another thread's
    :class:`Beside` runs where it is (a series' pairs: one lane gives the helper whole pairs
    while the other runs pairs here)."""
    global _OWNER
    before, _OWNER = _OWNER, threading.get_ident()
    try:
        yield
    finally:
        _OWNER = before


def _reserved_elsewhere() -> bool:
    """Whether the helper is reserved for another thread than this one."""
    return _OWNER not in (None, threading.get_ident())


class _Helper:
    """The child process and its two pipes; one call at a time."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _BOOT], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, close_fds=True)
        self.lock = threading.Lock()
        self._send((list(sys.path), os.getpid()))

    def _send(self, obj) -> None:
        pickle.dump(obj, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.flush()

    def call(self, fn: Callable, args: tuple) -> None:
        self._send((fn, args))

    def answer(self):
        ok, value = pickle.load(self.proc.stdout)
        if not ok:
            raise value
        return value

    def close(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def helper() -> _Helper | None:
    """The helper process (started on first use, kept for the run), or None where it does
    not pay or is not allowed."""
    global _HELPER
    if _reserved_elsewhere() or not _ENABLED or not _two_free() or not _PYTHON.fullmatch(
            os.path.basename(sys.executable or "")):     # embedded (QGIS) or frozen
        return None
    if _HELPER is not None and _HELPER.proc.poll() is not None:
        _discard()
    if _HELPER is None:
        try:
            _HELPER = _Helper()
        except OSError:
            return None
    return _HELPER


def helper_pid() -> int | None:
    """The running helper's process id (the benchmarks add its memory), or None."""
    return _HELPER.proc.pid if _HELPER is not None and _HELPER.proc.poll() is None else None


def release() -> None:
    """End the helper now, its memory given back (the next call starts a new one): after a
    call that left it large, e.g. a whole pair of a series."""
    _discard()


def _discard() -> None:
    """Forget the helper (broken or no longer wanted); the next tile starts a new one."""
    global _HELPER
    if _HELPER is not None:
        _HELPER.close()
    _HELPER = None


atexit.register(_discard)               # the helper ends with this process, pipes closed


class Abandoned(RuntimeError):
    """A :class:`Beside` call stopped by :meth:`Beside.abandon` (or whose helper failed,
    where it may not fall back) has no result."""


class Beside:
    """``fn(*args)`` computed in the helper process if there is one, else (or if the helper
    fails) in this process when :meth:`result` is asked for. ``fn`` must be importable."""

    def __init__(self, fn: Callable, *args) -> None:
        self._fn, self._args, self._abandoned = fn, args, False
        self._guard = threading.Lock()
        self._helper = helper()
        if self._helper is not None and not self._helper.lock.acquire(blocking=False):
            self._helper = None                # busy (another thread's call): here
        if self._helper is not None:
            try:
                self._helper.call(fn, args)
            except (OSError, pickle.PicklingError, TypeError, AttributeError):
                self._release(broken=True)     # not sent whole (or at all): here

    @property
    def remote(self) -> bool:
        """Whether the call went to the helper (else it runs here at :meth:`result`)."""
        return self._helper is not None

    def abandon(self) -> None:
        """Stop the call: the helper is killed (a new one starts on next use); a thread
        waiting for its :meth:`result` gets :class:`Abandoned`."""
        self._abandoned = True
        helper = self._helper
        if helper is not None:
            helper.proc.kill()
            self._release(broken=True)

    def _release(self, broken: bool = False) -> None:
        with self._guard:                      # abandon() and result() may both come here
            helper, self._helper = self._helper, None
        if helper is not None:
            helper.lock.release()
            if broken:
                _discard()

    def __del__(self) -> None:
        if getattr(self, "_helper", None) is not None:    # abandoned: its answer unread
            self._release(broken=True)

    def result(self, fallback: bool = True):
        """The result: computed here if the helper could not (``fallback``; else
        :class:`Abandoned`), :class:`Abandoned` once :meth:`abandon` was called."""
        helper = self._helper
        if helper is not None:
            broken = False
            try:
                return helper.answer()
            except (OSError, EOFError, pickle.UnpicklingError, TypeError, AttributeError):
                broken = True                  # killed, or an answer not read whole: here
            except ValueError:                 # its pipe closed under it by abandon()
                if not self._abandoned:
                    raise
            finally:
                self._release(broken)
        if self._abandoned or not fallback:
            raise Abandoned("the call was abandoned" if self._abandoned else
                            "the helper could not finish the call")
        return self._fn(*self._args)


def in_two_lanes(todo: list, here: Callable, away: Callable[..., Beside], took: Callable
                 ) -> tuple[list, bool]:
    """Run the items of ``todo`` in two lanes that each take the next item as they finish
    one: this thread's runs ``here(item)``, a second thread's hands ``away(item)`` (a
    :class:`Beside`, the helper reserved for it) and gives its answer to ``took(item,
    answer)``; where the helper cannot run (or is lost), this thread's lane does the rest.
    Once the second lane has no item left, the helper, warm, serves this thread's item too;
    it is ended when both are done.
    What is left (items that did not fit their share, :class:`ResourceError`), and whether
    the helper ran any. An error in either lane stops both: the helper's item is
    abandoned."""
    queue, lock, ready = deque(todo), threading.Lock(), threading.Event()
    left: list = []
    state: dict = {"job": None, "stop": False, "remote": False, "error": None}

    def take():
        with lock:
            return queue.popleft() if queue and not state["stop"] else None

    def lane() -> None:
        with reserved():                          # then warm for this lane's last item
            ready.set()
            serve()

    def serve() -> None:
        while (item := take()) is not None:
            job = away(item)
            with lock:
                state["job"], stop = job, state["stop"]
            if stop or not job.remote:        # stopped, or no helper after all
                job.abandon()
                with lock:
                    queue.appendleft(item)
                return
            try:
                took(item, job.result(fallback=False))
                state["remote"] = True
            except ResourceError:
                left.append(item)
            except Abandoned:                 # stopped, or the helper lost: not here
                with lock:
                    queue.appendleft(item)
                return
            except BaseException as exc:      # the pair's own error: both lanes stop
                with lock:
                    state["error"], state["stop"] = exc, True
                return

    worker = threading.Thread(target=lane, daemon=True)
    worker.start()
    ready.wait()
    try:
        while (item := take()) is not None:
            try:
                here(item)
            except ResourceError:
                left.append(item)
    except BaseException:
        with lock:
            state["stop"], job = True, state["job"]
        if job is not None:
            job.abandon()                         # the helper's item stops with this one
        worker.join()
        raise
    worker.join()
    release()                                     # the items' leftovers out of its memory
    if state["error"] is not None:
        raise state["error"]
    return left + list(queue), state["remote"]


def _watch(parent: int) -> None:
    """End the helper as soon as its caller (process ``parent``) is gone, also in the middle
    of a call: a killed run leaves nothing running (nor holding its folders' locks)."""
    while os.getppid() == parent:
        time.sleep(WATCH_SECONDS)
    os._exit(0)


def _serve(parent: int) -> None:
    """The helper's loop: calls in, results (or the exception) out, until its input ends
    or its caller is gone. It starts no helper of its own (a call that would use one, e.g.
    a whole pair of a series, runs all its stages here)."""
    enable(False)
    threading.Thread(target=_watch, args=(parent,), daemon=True).start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the caller's Ctrl-C is the caller's
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr                     # nothing else may write to the pipe
    while True:
        try:
            fn, args = pickle.load(stdin)
        except EOFError:
            return
        try:
            answer = (True, fn(*args))
        except Exception as exc:           # noqa: BLE001 - raised again in the caller
            answer = (False, exc)
        try:
            pickle.dump(answer, stdout, protocol=pickle.HIGHEST_PROTOCOL)
            stdout.flush()
        except BrokenPipeError:             # the caller is gone (killed): nothing to say,
            os._exit(0)                     # nor a buffer to flush at exit
