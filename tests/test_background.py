"""The calibration fits' worker process: results, errors, and jobs that outlive it."""

from __future__ import annotations

import errno
import math
import os
import time

import pytest

from handfusion.fusion import background


def test_a_fit_runs_in_the_worker_process():
    assert background.prestart()
    assert background.start(os.getpid).result() != os.getpid()
    assert background.start(math.hypot, 3.0, 4.0).result() == 5.0


def test_a_fits_error_is_raised_where_its_result_is_asked_for():
    fit = background.start(math.sqrt, -1.0)
    with pytest.raises(ValueError, match="math domain error"):
        fit.result()
    assert background.start(math.sqrt, 4.0).result() == 2.0  # the worker goes on


def test_a_job_that_does_not_pickle_runs_on_a_thread_here():
    assert background.start(lambda: os.getpid()).result() == os.getpid()
    assert background.start(os.getpid, process=False).result() == os.getpid()


def _open_writer(fifo, timeout_s: float = 60.0) -> int:
    """The write end of ``fifo`` once a reader has it open (a guard against a hang, not a measure)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as exc:  # ENXIO: nobody reads it yet
            if exc.errno != errno.ENXIO or time.monotonic() > deadline:
                raise
            time.sleep(0.001)


def test_the_jobs_of_a_worker_that_died_run_here(tmp_path):
    # The busy job reads a FIFO: it blocks until this test writes, so it is known to be running when the worker dies.
    fifo = tmp_path / "busy"
    os.mkfifo(fifo)
    worker = background._Worker()
    try:
        busy, queued = background.Fit(fifo.read_text, ()), background.Fit(os.getpid, ())
        assert worker.submit(busy) and worker.submit(queued)
        held = _open_writer(fifo)  # the worker has the FIFO open: it is running the busy job
        worker._proc.kill()
        os.close(held)  # only now: closed earlier, the busy job would have ended in the worker
        assert queued.result() == os.getpid()  # run again on a thread of this process
        fd = _open_writer(fifo)  # the busy job, run again here, reads the FIFO again
        os.write(fd, b"done here")
        os.close(fd)
        assert busy.result() == "done here"
        assert not worker.alive and not worker.submit(background.Fit(os.getpid, ()))
    finally:
        worker.close()


def test_the_worker_module_imports_nothing_of_the_package_and_preloads_what_it_is_told():
    import subprocess
    import sys

    code = "import sys, handfusion.fusion.background as b\nprint(sorted(m for m in sys.modules if m.startswith('handfusion')))\n"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "['handfusion', 'handfusion.fusion', 'handfusion.fusion.background']"
    worker = background._Worker(("handfusion.fusion.imu_chain",))
    try:  # the preloaded module is there before the first job asks for it
        fit = background.Fit(eval, ("'handfusion.fusion.imu_chain' in __import__('sys').modules",))
        assert worker.submit(fit) and fit.result() is True
    finally:
        worker.close()
