"""The tracker's heavy calibration fits, run off the ticks: in a worker process, else on a thread.

A glove refit or an arm fit takes 0.2-1 s; the ticks must not stop for it.  On a thread it shares
the interpreter with the ticks (numpy gives the interpreter back only inside large array
operations), so both slow down.  A worker process runs it on a core of its own.

One worker serves every tracker of this process: ``python -m handfusion.fusion.background``,
started by the first tracker that asks for it (:func:`prestart`) with its BLAS and OpenMP on one
thread, fed ``(fn, args)`` pickles over a pipe, one job at a time in the order given.  It imports
the modules its starter names (the calibration fits') before its first job, so the first fit does
not wait for them; this module imports nothing of the package, so any stage may use it.  Where it
cannot start, or dies, the jobs run on a thread here instead: the same functions on the same
arguments, so the same results (bit for bit where this process's BLAS runs on one thread too; else
apart by the float rounding of its threads).  A job's exception is raised where its result is asked for.
"""

from __future__ import annotations

import atexit
import importlib
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
from pathlib import Path

_HEADER = struct.Struct("<Q")  # the length of the pickle that follows
#: Set for the worker: one BLAS / OpenMP thread each (the machine's other core runs the ticks).
_ONE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}


class Fit:
    """One job, ``fn(*args)``; :meth:`result` waits for it and returns (or raises) what it did."""

    def __init__(self, fn, args: tuple):
        self._fn, self._args = fn, args
        self._done = threading.Event()
        self._value = self._error = None

    def _finish(self, value=None, error: BaseException | None = None) -> None:
        self._value, self._error = value, error
        self._fn = self._args = None  # its inputs are no longer needed
        self._done.set()

    def _run_here(self) -> None:
        try:
            self._finish(self._fn(*self._args))
        except BaseException as exc:  # noqa: BLE001 - handed to whoever asks for the result
            self._finish(error=exc)

    def _run_on_thread(self) -> None:
        threading.Thread(target=self._run_here, name="handfusion-calibration", daemon=True).start()

    def result(self):
        self._done.wait()
        if self._error is not None:
            raise self._error
        return self._value


def start(fn, *args, process: bool = True) -> Fit:
    """Start ``fn(*args)`` (``fn`` a module-level function, it and ``args`` picklable) in the worker
    process, or on a thread if ``process`` is False or there is no worker."""
    fit = Fit(fn, args)
    worker = _worker() if process else None
    if worker is None or not worker.submit(fit):
        fit._run_on_thread()
    return fit


def prestart(preload: tuple[str, ...] = ()) -> bool:
    """Start the worker now (if it is not running) so that it is ready by the first fit, importing the
    modules named in ``preload`` (e.g. ``"handfusion.sensors.glove.calibration"``) before its first job;
    whether there is one."""
    return _worker(preload) is not None


class _Worker:
    def __init__(self, preload: tuple[str, ...] = ()):
        env = {**os.environ, **_ONE_THREAD}
        # The worker imports this package as this process does, installed or from a checkout.
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        self._proc = subprocess.Popen(
            [sys.executable, "-m", __name__, *preload],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
            close_fds=True,
        )
        self._lock = threading.Lock()
        self._pending: dict[int, Fit] = {}
        self._next_id = 0
        self._outbox: queue.Queue = queue.Queue()
        self.alive = True
        # Writing waits while the worker is busy (a pipe holds 64 KiB): a thread of its own does it.
        threading.Thread(target=self._send, name="handfusion-worker-send", daemon=True).start()
        threading.Thread(target=self._receive, name="handfusion-worker-receive", daemon=True).start()

    def submit(self, fit: Fit) -> bool:
        try:
            payload = pickle.dumps((fit._fn, fit._args), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # noqa: BLE001 - not picklable: it runs here instead
            return False
        with self._lock:
            if not self.alive:
                return False
            job, self._next_id = self._next_id, self._next_id + 1
            self._pending[job] = fit
        self._outbox.put(_HEADER.pack(job) + _HEADER.pack(len(payload)) + payload)
        return True

    def _send(self) -> None:
        try:
            while (message := self._outbox.get()) is not None:
                self._proc.stdin.write(message)
                self._proc.stdin.flush()
        except (OSError, ValueError):
            self._lost()

    def _receive(self) -> None:
        try:
            while True:
                head = _read_exactly(self._proc.stdout, 2 * _HEADER.size)
                if head is None:
                    break
                job, size = _HEADER.unpack_from(head)[0], _HEADER.unpack_from(head, _HEADER.size)[0]
                body = _read_exactly(self._proc.stdout, size)
                if body is None:
                    break
                try:
                    ok, value = pickle.loads(body)
                except Exception as exc:  # noqa: BLE001 - e.g. a class this process cannot import
                    ok, value = False, RuntimeError(f"the calibration worker's result could not be read: {exc!r}")
                with self._lock:
                    fit = self._pending.pop(job)
                if ok:
                    fit._finish(value)
                else:
                    fit._finish(error=value)
        except (OSError, ValueError):
            pass
        self._lost()

    def _lost(self) -> None:
        """The worker is gone: what it had not finished runs on threads here (the jobs kept their inputs)."""
        with self._lock:
            self.alive = False
            orphans, self._pending = list(self._pending.values()), {}
        for fit in orphans:
            try:
                fit._run_on_thread()
            except RuntimeError as exc:  # no new threads: the interpreter is shutting down
                fit._finish(error=exc)

    def close(self) -> None:
        with self._lock:
            self.alive = False  # no new jobs; the receiver ends at the worker's end of file
        self._outbox.put(None)
        try:
            self._proc.stdin.close()
            self._proc.wait(timeout=5)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self._proc.kill()


_lock = threading.Lock()
_current: _Worker | None = None
_failed = False


def _worker(preload: tuple[str, ...] = ()) -> _Worker | None:
    global _current, _failed
    with _lock:
        if _current is not None and not _current.alive:
            _current, _failed = None, True  # one that died is not started again (it would likely die again)
        if _current is None and not _failed:
            try:
                _current = _Worker(preload)
                atexit.register(_current.close)
            except OSError:
                _failed = True
        return _current


def _read_exactly(stream, n: int) -> bytes | None:
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _serve(preload: list[str]) -> None:
    """The worker's loop: jobs from stdin, results to stdout, until stdin closes."""
    inbox, outbox = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # a job's prints must not enter the results' pipe
    for name in preload:  # what the fits use, imported before the first job arrives
        importlib.import_module(name)
    from handfusion.memory import release_freed_memory  # the worker only: this module imports nothing of the package

    while (head := _read_exactly(inbox, 2 * _HEADER.size)) is not None:
        job, size = _HEADER.unpack_from(head)[0], _HEADER.unpack_from(head, _HEADER.size)[0]
        body = _read_exactly(inbox, size)
        if body is None:
            break
        try:
            fn, args = pickle.loads(body)
            reply = (True, fn(*args))
        except BaseException as exc:  # noqa: BLE001 - sent back, raised by Fit.result()
            reply = (False, exc)
        try:
            payload = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            payload = pickle.dumps((False, RuntimeError(f"the calibration worker could not send back its result: {exc!r}")))
        outbox.write(_HEADER.pack(job) + _HEADER.pack(len(payload)) + payload)
        outbox.flush()
        # A job's inputs and result, and the heap it freed, go back before the next job comes: the next
        # fit starts from what is still in use, not from the largest the last one took.
        del body, reply, payload
        fn = args = None
        release_freed_memory()


if __name__ == "__main__":
    _serve(sys.argv[1:])
