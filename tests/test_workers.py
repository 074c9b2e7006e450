"""pipeline.workers: jobs in order, a job past its CPU-time limit killed from outside and replaced."""
import time

import pytest

from pipeline.workers import JobError, Workers


def job(x):
    """Sleeps x s in a way SIGALRM could not interrupt either (a busy loop stands for a compiled
    kernel that does not return); negative x raises."""
    if x < 0:
        raise ValueError("negative")
    t0 = time.monotonic()
    while time.monotonic() - t0 < x:
        pass
    return x


def test_results_keep_the_order_of_the_jobs_and_an_escaped_error_is_raised_in_the_parent():
    with Workers(job, 2, 30.0, lambda j, s: "killed") as w:
        assert w.map([0.2, 0.0, 0.1]) == [0.2, 0.0, 0.1]
        with pytest.raises(JobError, match="1 of 4 job.*ValueError: negative"):
            w.map([0.2, 0.0, -1, 0.1])
        assert w.map([0.0]) == [0.0] and w.killed == 0  # the workers live on


def test_a_job_past_its_limit_is_killed_and_the_worker_replaced():
    t0 = time.monotonic()
    with Workers(job, 2, 1.0, lambda j, s: f"killed {j} after {s:.0f} s") as w:
        out = w.map([60.0, 0.1, 0.1, 60.0, 0.1])
        assert time.monotonic() - t0 < 10.0  # not 60 s
        assert out[1:3] == [0.1, 0.1] and out[4] == 0.1
        assert out[0].startswith("killed 60.0 after 1") and out[3].startswith("killed 60.0")
        assert w.killed == 2
        assert w.map([0.1, 0.2]) == [0.1, 0.2]  # the replacements work


def wait(x):
    """Waits x s without using the CPU."""
    time.sleep(x)
    return x


def test_a_job_that_waits_is_not_killed():
    """The limit is CPU time: a job sleeping 1.5 s past a 0.3 s limit returns."""
    with Workers(wait, 1, 0.3, lambda j, s: "killed") as w:
        assert w.map([1.5]) == [1.5] and w.killed == 0


def test_cpu_seconds_counts_a_process_cpu_time():
    import os

    from pipeline.workers import cpu_seconds
    c0, p0 = cpu_seconds(os.getpid()), time.process_time()
    job(0.3)
    assert cpu_seconds(os.getpid()) - c0 == pytest.approx(time.process_time() - p0, abs=0.05)


def test_no_workers_is_an_error():
    with pytest.raises(ValueError, match="at least one worker"):
        Workers(job, 0, 1.0, lambda j, s: None)
