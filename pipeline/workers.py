"""Worker processes whose jobs have a CPU-time limit enforced from outside.

A model run limits itself with `model_run.cpu_limit` (SIGPROF), but the signal is only
handled when a compiled kernel returns to Python: a kernel that loops for minutes on one call
(the quasi-static substeps of a stiff path) ignores it. `Workers.map` therefore also watches
each job from the parent and kills a worker whose job has used more than `kill_after` seconds
of CPU time (`cpu_seconds`, from /proc: Linux), records `on_kill(job, seconds)` as that job's
result and starts a fresh worker. CPU time, not wall time: a job waiting for a loaded machine's
cores is not killed for it. Results keep the order
of the jobs; a job's function returns its expected failures as values, and an exception that
escapes it (a bug) is raised again in the parent as JobError, once every job of the map is back.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from multiprocessing.connection import wait


class JobError(Exception):
    """An exception escaped a job's function in a worker: "Type: message" and its traceback."""


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) [s] the process `pid` has used so far (/proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rpartition(")")[2].split()  # after the command name: fields 3 on
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime (fields 14, 15)


class _Escaped:
    """What a worker sends back for a job whose function raised."""

    def __init__(self, text: str):
        self.text = text


def _serve(conn, fn) -> None:
    """Worker loop: receive a job, send fn(job); None ends it."""
    while True:
        job = conn.recv()
        if job is None:
            return
        try:
            out = fn(job)
        except Exception as exc:  # the worker lives on; the parent raises it (Workers.map)
            out = _Escaped(f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        conn.send(out)


class Workers:
    """`n` worker processes running fn(job); a job that used more than `kill_after` [s] of CPU
    time is killed and its result is on_kill(job, CPU seconds used)."""

    def __init__(self, fn, n: int, kill_after: float, on_kill):
        if n < 1:
            raise ValueError(f"need at least one worker, got {n}")
        self.fn, self.kill_after, self.on_kill = fn, float(kill_after), on_kill
        self.killed = 0
        self._ctx = mp.get_context("fork")
        self._idle = [self._start() for _ in range(n)]

    def _start(self):
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child, self.fn), daemon=True)
        proc.start()
        child.close()
        return proc, parent

    def map(self, jobs: list) -> list:
        out = [None] * len(jobs)
        todo = list(enumerate(jobs))[::-1]
        busy = {}  # conn -> (index, the worker's CPU time at the job's start, process)
        while todo or busy:
            while todo and self._idle:
                k, job = todo.pop()
                proc, conn = self._idle.pop()
                busy[conn] = (k, cpu_seconds(proc.pid), proc)
                conn.send(job)
            for conn in wait(list(busy), timeout=0.5):
                k, _, proc = busy.pop(conn)
                out[k] = conn.recv()
                self._idle.append((proc, conn))
            for conn, (k, c0, proc) in list(busy.items()):
                used = cpu_seconds(proc.pid) - c0
                if used > self.kill_after:
                    proc.kill()
                    proc.join()
                    conn.close()
                    del busy[conn]
                    self.killed += 1
                    out[k] = self.on_kill(jobs[k], used)
                    self._idle.append(self._start())
        escaped = [o for o in out if isinstance(o, _Escaped)]
        if escaped:
            raise JobError(f"{len(escaped)} of {len(jobs)} job(s) raised; the first: {escaped[0].text}")
        return out

    def close(self) -> None:
        for proc, conn in self._idle:
            conn.send(None)
            conn.close()
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
        self._idle = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
