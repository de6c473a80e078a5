"""Independent pieces of work run in-process, on a local Dask cluster or on a running one.

:func:`run_pieces` is the one entry point: named pieces (sessions, shards of frames,
recordings), a module-level function of one piece, and where to run them.  Results stream back
as they finish; a piece that raises is retried (``retries``), a piece whose worker died is
rescheduled on another one by the Dask scheduler; a piece that still fails is reported by name
in one :class:`PiecesFailed` that keeps every result that came back.  Whatever runs them, each
piece computes the same thing: a piece's seeds come from the piece, never from the worker.

``dask.distributed`` is an optional dependency (the ``cluster`` extra): without it everything
runs in-process.
"""

from __future__ import annotations

import logging
import os
import pickle
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from ..io.joint_files import InputError

#: How long to wait for a scheduler at ``--scheduler ADDRESS`` (s).
CONNECT_TIMEOUT_S = 20.0


class PiecesFailed(RuntimeError):
    """Some pieces failed after their retries; ``run`` holds every result that came back."""

    def __init__(self, run: PieceRun, what: str = "pieces"):
        self.run = run
        failed = ", ".join(f"{name} ({message})" for name, message in run.failed.items())
        super().__init__(f"{len(run.failed)} of {len(run.names)} {what} failed: {failed}; the other {len(run.results)} are kept")


@dataclass(frozen=True)
class PieceRun:
    """What :func:`run_pieces` did.

    Attributes:
        names: every piece, in the order given.
        results: ``{name: result}`` of the pieces that have one (ran now or found complete), in
            piece order.
        ran: the pieces computed in this run; ``skipped``: those already complete.
        errors: ``{name: exception}`` of the pieces that failed after their retries.
        where: ``"in-process"``, ``"local cluster (N workers)"`` or the scheduler's address.
        seconds: wall-clock time of the run (s).
    """

    names: tuple[str, ...]
    results: dict
    ran: tuple[str, ...]
    skipped: tuple[str, ...]
    errors: dict = field(default_factory=dict)
    where: str = "in-process"
    seconds: float = 0.0

    @property
    def failed(self) -> dict[str, str]:
        """``{name: "ExceptionType: message"}`` of the failed pieces."""
        return {name: _describe(exc) for name, exc in self.errors.items()}


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _call(fn: Callable, arg):
    """Run one piece in a worker: one torch thread, so that N workers use N cores."""
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    return fn(arg)


def _call_sent(fn: Callable, arg) -> tuple:
    """:func:`_call` in a Dask worker, its value sent back as ``(pickle, buffers)``: the pickle's
    head and each array's buffer out of band (:func:`_received` rebuilds it).  A value Dask pickles
    whole (any object of ours) costs the worker twice its arrays' size while it is sent; arrays
    alone it sends from where they are."""
    import numpy as np

    buffers = []
    head = pickle.dumps(_call(fn, arg), protocol=5, buffer_callback=buffers.append)
    return head, [np.frombuffer(b.raw(), np.uint8) for b in buffers]


def _received(sent: tuple):
    """The value :func:`_call_sent` sent (its arrays view the received buffers)."""
    head, buffers = sent
    return pickle.loads(head, buffers=buffers)


def dask_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def piece_key(prefix: str, name: str, fn: Callable, arg) -> str:
    """The Dask key of a piece: its name and a digest of what it computes (same work, same key)."""
    from dask.base import tokenize

    return f"{prefix}-{name}-{tokenize(fn, arg)}"


def run_pieces(
    pieces: Mapping[str, object],
    fn: Callable,
    *,
    scheduler=None,
    workers: int | None = None,
    retries: int = 2,
    progress: bool = True,
    skip: Callable | None = None,
    on_result: Callable | None = None,
    desc: str = "pieces",
) -> PieceRun:
    """Run ``fn(arg)`` for every ``name: arg`` of ``pieces`` and collect the results by name.

    Where: ``scheduler`` (an address such as ``tcp://host:8786``, or a ``distributed.Client``)
    runs them on that cluster; else ``workers == 1`` runs them in this process, one after the
    other; else a local cluster of ``min(workers or cpu count, pieces to run)`` worker processes
    with one thread each (in-process when that is 1, or when Dask is not installed).
    ``fn`` must be importable by the workers (a module-level function, or a ``functools.partial``
    of one).  ``skip(name, arg)`` returns the result of a piece already complete on disk (it is
    not run) or ``None``.  ``on_result(name, result)`` is called here as each piece finishes, in
    the order they finish.  A piece that raises is run again up to ``retries`` times.  Raises
    :class:`PiecesFailed` naming every piece that still failed, after all others finished.
    """
    start = time.perf_counter()
    names = tuple(pieces)
    results, skipped = {}, []
    for name in names:
        done = skip(name, pieces[name]) if skip is not None else None
        if done is not None:
            results[name] = done
            skipped.append(name)
    todo = {name: pieces[name] for name in names if name not in results}
    bar = _bar(len(names), len(skipped), desc, progress)
    errors: dict = {}
    try:
        where = "in-process"
        if todo:
            where = _dispatch(todo, fn, scheduler, workers, retries, results, errors, bar, on_result, desc)
    finally:
        if bar is not None:
            bar.close()
    run = PieceRun(
        names,
        {n: results[n] for n in names if n in results},
        tuple(n for n in names if n in todo and n in results),
        tuple(skipped),
        {n: errors[n] for n in names if n in errors},
        where,
        time.perf_counter() - start,
    )
    if errors:
        raise PiecesFailed(run, desc)
    return run


def _bar(total: int, initial: int, desc: str, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="piece", file=sys.stderr, leave=False)


def _dispatch(todo, fn, scheduler, workers, retries, results, errors, bar, on_result, desc) -> str:
    """Run ``todo`` where asked, filling ``results`` and ``errors``; returns where it ran."""
    if scheduler is None:
        n = min(workers or os.cpu_count() or 1, len(todo))
        if n <= 1 or not dask_available():
            _run_serial(todo, fn, retries, results, errors, bar, on_result)
            return "in-process"
        from distributed import Client

        with local_cluster(n) as cluster, Client(cluster) as client:
            _run_dask(client, todo, fn, retries, results, errors, bar, on_result, desc)
        return f"local cluster ({n} workers)"
    if isinstance(scheduler, str):
        with connect(scheduler) as client:
            _run_dask(client, todo, fn, retries, results, errors, bar, on_result, desc)
        return scheduler
    _run_dask(scheduler, todo, fn, retries, results, errors, bar, on_result, desc)
    return str(scheduler.scheduler.address)


#: Dask settings of the local cluster's workers.  Dask sets glibc's ``MALLOC_TRIM_THRESHOLD_``,
#: which also pins its mmap threshold: every large numpy temporary is then fresh pages from the
#: kernel (+45 % CPU simulating a session).  The sampling profiler is only for the dashboard.
LOCAL_WORKER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
}


def local_cluster(n_workers: int):
    """A ``distributed.LocalCluster`` of ``n_workers`` processes with one thread each, as
    :func:`run_pieces` starts it (no dashboard, quiet logs, :data:`LOCAL_WORKER_CONFIG`)."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_WORKER_CONFIG):  # read as the nannies start, passed on to the workers
        return LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL
        )


def connect(address: str):
    """A ``distributed.Client`` of the running scheduler at ``address``; :class:`InputError` if
    Dask is missing or nothing answers there."""
    if not dask_available():
        raise InputError(f"--scheduler {address}: needs dask.distributed (pip install 'handfusion[cluster]')")
    from distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: no Dask scheduler answers there ({_describe(exc)})") from None


def _finish(name, result, results, bar, on_result) -> None:
    results[name] = result
    if on_result is not None:
        on_result(name, result)
    if bar is not None:
        bar.update(1)


def _run_serial(todo, fn, retries, results, errors, bar, on_result) -> None:
    for name, arg in todo.items():  # pieces: each a whole unit of work
        for attempt in range(retries + 1):
            try:
                result = _call(fn, arg)
            except Exception as exc:  # noqa: BLE001 - any failure of a piece is reported by name
                if attempt == retries:
                    errors[name] = exc
                    if bar is not None:
                        bar.update(1)
                continue
            _finish(name, result, results, bar, on_result)
            break


def _run_dask(client, todo, fn, retries, results, errors, bar, on_result, desc) -> None:
    from distributed import as_completed

    futures = {
        client.submit(_call_sent, fn, arg, key=piece_key(desc, name, fn, arg), retries=retries, pure=False): name
        for name, arg in todo.items()
    }
    try:
        for future in as_completed(futures):
            name = futures[future]
            try:
                result = _received(future.result())
            except Exception as exc:  # noqa: BLE001 - a failed piece (its own error, or KilledWorker)
                errors[name] = exc
                if bar is not None:
                    bar.update(1)
            else:
                _finish(name, result, results, bar, on_result)
            future.release()
    except BaseException:
        client.cancel(list(futures))
        raise
