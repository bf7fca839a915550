"""The process-pool runner: independent jobs on worker processes, results in job order, progress on the way.

    results = run_parallel(fn, jobs, workers=2, desc="episodes", unit="ep")

The contract, the same for every backend:

* ``fn(job, report) -> result`` is a module-level (picklable) function; ``job`` and ``result`` are picklable;
  ``report(n)`` tells the parent that ``n`` more units of work (steps) are done. ``fn`` must compute its result
  from ``job`` alone (a worker may keep caches across jobs, e.g. an env it resets, in ``fn``'s module: that is
  ``fn``'s business), so that results depend neither on the backend nor on the number of workers.
* The parent gets ``on_result(job, result, done)`` in completion order (``done``: results so far, this one
  included), ``on_progress(n)`` for every report, and a tqdm bar of jobs (and one of steps once steps are
  reported) on stderr; :func:`run_parallel` returns the results in job order.
* A job that raises stops the run: the other workers are terminated, then :class:`WorkerError` (with the job and
  the worker's traceback) propagates. So does a worker that dies (killed, out of memory), naming the job it held.

Backends (``backend=``):

* ``"process"``: ``workers`` processes started with ``spawn`` (a fresh interpreter: no forked locks or thread
  pools), each on one core (``OMP_NUM_THREADS=1`` set before it imports numpy) and ignoring SIGINT, so Ctrl-C
  reaches the parent only, which terminates the workers before ``KeyboardInterrupt`` propagates. The parent sends
  a worker its next job when it is done with one, over a pipe of its own, so it knows which job a worker holds
  when it dies.
* ``"inline"``: the jobs one after another in this process (no start-up cost; the debugger works; a job's
  exception is a :class:`WorkerError` too). Its results are those of the processes as long as ``fn`` depends only
  on its job (and the process runs numpy on one thread: the scripts set ``OMP_NUM_THREADS=1`` before numpy).
* ``"auto"`` (the default): inline for one worker, processes otherwise.

* ``"ray"``: each job a Ray task (one CPU), at most ``workers`` of them in flight, on the Ray cluster this process
  is connected to (:func:`connect_ray`: ``ray start`` on each node, then ``--ray-address auto`` on the head node),
  or else on a local Ray instance of ``workers`` CPUs started for the run and shut down after it. A task whose
  worker process dies (killed, out of memory, a node lost) is retried, up to :data:`RAY_RETRIES` times, from its
  job: a job's result arrives once, so no job is lost or counted twice (its progress reports are deduplicated
  too). A job that raises is not retried: the run stops as with processes, the tasks in flight cancelled. Ray is
  an optional dependency (``pip install 'g1-locomanip[ray]'``); the other backends do not import it.

A new backend is a function ``backend(fn, jobs, workers, events, label)`` that runs every job once, calls
``events.steps(n)`` for each report and ``events.done(index, result)`` for each result, raises
:class:`WorkerError` when a job fails, and is added to :data:`BACKENDS`.
"""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

__all__ = ["BACKENDS", "RAY_RETRIES", "Backend", "Events", "WorkerError", "connect_ray", "echo", "ray_available",
           "run_parallel"]


class WorkerError(RuntimeError):
    """A job failed in a worker (``traceback``: the worker's), or a worker died while it held ``job``."""

    def __init__(self, message: str, job: Any = None, traceback: str | None = None) -> None:
        super().__init__(message)
        self.job = job
        self.traceback = traceback


class Events(Protocol):
    """What a backend tells the runner: ``steps(n)`` for every report, ``done(index, result)`` for job ``index``
    of the list."""

    def steps(self, n: int) -> None: ...
    def done(self, index: int, result: Any) -> None: ...


#: ``fn(job, report) -> result``
JobFn = Callable[[Any, Callable[[int], None]], Any]
#: ``backend(fn, jobs, workers, events, label)``: runs every job once, reporting to ``events``; ``label(job)`` names
#: a job in its errors
Backend = Callable[[JobFn, Sequence[Any], int, Events, Callable[[Any], str]], None]


def echo(line: str) -> None:
    """Print ``line`` to stdout above the progress bars (``tqdm.write``)."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stdout)
    sys.stdout.flush()


# ---------------------------------------------------------------------------------------------------- inline
def _run_inline(fn: JobFn, jobs: Sequence[Any], workers: int, events: Events, label: Callable[[Any], str]) -> None:
    """The jobs one after another in this process (one worker, whatever ``workers`` says)."""
    for index, job in enumerate(jobs):
        try:
            result = fn(job, events.steps)
        except Exception as exc:
            tb = traceback.format_exc()
            raise WorkerError(f"{label(job)} failed:\n{tb}", job=job, traceback=tb) from exc
        events.done(index, result)


# ---------------------------------------------------------------------------------------------------- processes
def _worker_main(fn: JobFn, conn: mp_connection.Connection) -> None:
    """A worker: ``(index, job)`` from ``conn`` until ``None``; back to the parent, written at once (no feeder
    thread, so nothing sent is lost if the worker dies): ``("steps", n)``, ``("done", index, result)`` and
    ``("error", index, traceback)``, after which it exits."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C belongs to the parent, which terminates the workers
    os.environ["OMP_NUM_THREADS"] = "1"
    while (task := conn.recv()) is not None:
        index, job = task
        try:
            result = fn(job, lambda n: conn.send(("steps", int(n))))
        except Exception:
            conn.send(("error", index, traceback.format_exc()))
            return
        conn.send(("done", index, result))


@contextmanager
def _spawn_settings() -> Iterator[None]:
    """While the workers start: OMP_NUM_THREADS=1 for them (set before they import numpy) and SIGINT ignored (they
    inherit SIG_IGN, so Python installs no Ctrl-C handler in them: Ctrl-C in a terminal reaches the parent only)."""
    old_omp = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    in_main = threading.current_thread() is threading.main_thread()
    old_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
    try:
        yield
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old_sigint)
        if old_omp is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = old_omp


def _run_processes(fn: JobFn, jobs: Sequence[Any], workers: int, events: Events,
                   label: Callable[[Any], str]) -> None:
    """The jobs on ``workers`` spawned processes, each sent its next job by the parent when it is done with one
    (so the parent always knows which job a worker holds). On any exception (Ctrl-C's KeyboardInterrupt, a job's
    error, a worker that died) the workers are terminated before it propagates, so none of them works on."""
    ctx = mp.get_context("spawn")
    pipes = [ctx.Pipe() for _ in range(workers)]
    procs = [ctx.Process(target=_worker_main, args=(fn, child), name=f"worker-{i}", daemon=True)
             for i, (_, child) in enumerate(pipes)]
    conns = [parent for parent, _ in pipes]
    holding: dict[int, int | None] = {}  # worker -> index of the job it holds (None: told to stop)
    pending = iter(range(len(jobs)))
    remaining = len(jobs)

    def died(w: int, index: int | None) -> WorkerError:
        p = procs[w]
        p.join(timeout=1.0)
        job = jobs[index] if index is not None else None
        return WorkerError(f"worker {p.name} (pid {p.pid}) died with exit code {p.exitcode}"
                           + (f" while running {label(job)}" if index is not None else ""), job=job)

    def dispatch(w: int) -> None:
        index = next(pending, None)
        holding[w] = index
        try:
            conns[w].send(None if index is None else (index, jobs[index]))
        except OSError:  # a broken pipe: the worker is gone
            if index is not None:
                raise died(w, index) from None

    finished = False
    try:
        with _spawn_settings():
            for p in procs:
                p.start()
        for _, child in pipes:
            child.close()  # the workers hold their ends: a dead worker's pipe reads as EOF here
        for w in range(workers):
            dispatch(w)
        while remaining:
            live = [w for w in range(workers) if holding.get(w) is not None]
            ready = mp_connection.wait([conns[w] for w in live] + [procs[w].sentinel for w in live])
            for w in live:
                while conns[w].poll():  # every message a worker sent, before looking at its death
                    try:
                        kind, *msg = conns[w].recv()
                    except EOFError:
                        raise died(w, holding[w]) from None
                    if kind == "steps":
                        events.steps(msg[0])
                    elif kind == "done":
                        remaining -= 1
                        dispatch(w)  # first: the worker goes on while the parent reports
                        events.done(msg[0], msg[1])
                    elif kind == "error":
                        job = jobs[msg[0]]
                        raise WorkerError(f"{label(job)} failed in a worker:\n{msg[1]}", job=job, traceback=msg[1])
                    if holding[w] is None:
                        break
                if holding[w] is not None and procs[w].sentinel in ready and not conns[w].poll():
                    raise died(w, holding[w])  # exited (killed, out of memory, crashed) while it held a job
        finished = True
    finally:
        if not finished:
            for p in procs:
                if p.is_alive():
                    p.terminate()
        for p in procs:
            if p.pid is not None:
                p.join()
        for conn in conns:
            conn.close()


# ---------------------------------------------------------------------------------------------------- ray
#: How many times a Ray task is run again after its worker process died (not after the job raised).
RAY_RETRIES = 3
#: A Ray task posts its progress at most this often (s), and the parent takes it as often (or when a job ends):
#: each is a call to the progress actor, whose Python process shares the cores with the workers (at a 0.5 s
#: report and a 0.2 s poll through ``ray.util.queue.Queue``, the actor and the parent took ~8% of a core here;
#: with these, ~4%: ``ps`` over a 20-episode collection).
_RAY_REPORT_EVERY_S = 1.0
_RAY_POLL_S = 1.0


class _ProgressBoard:
    """The Ray backend's progress actor: the running step total of each job (``post``, by the tasks, fire and
    forget), handed to the parent in one call (``take``: the totals posted since the last take)."""

    def __init__(self) -> None:
        self._totals: dict[int, int] = {}

    def post(self, index: int, total: int) -> None:
        if total > self._totals.get(index, -1):
            self._totals[index] = total

    def take(self) -> dict[int, int]:
        totals, self._totals = self._totals, {}
        return totals


def ray_available() -> bool:
    """Whether Ray is installed (the ``ray`` extra)."""
    return importlib.util.find_spec("ray") is not None


def _import_ray():
    try:
        import ray
    except ImportError as err:
        raise ImportError("the ray backend needs Ray: pip install 'g1-locomanip[ray]' (or pip install ray)") from err
    return ray


#: The nice value of the worker processes of a local Ray instance started here (Ray's default is 15). An episode is
#: one CPU-bound thread; at nice 15 every nice-0 process that wakes (the driver, Ray's own services, anything else on
#: the machine) preempts it, and the kernel balances the cores by weight, so a nice-15 worker can share a core with a
#: nice-0 process while it waits. Measured here (10 episodes each, a Ray worker and a local process side by side on
#: the 2 cores): at nice 15 the Ray episodes took 1.1-1.8x as long as the process's, at nice 0 the same (0.97-0.99x).
#: On a cluster the nodes' own setting applies: ``RAY_worker_niceness=0 ray start ...`` (README).
RAY_WORKER_NICENESS = 0


def connect_ray(address: str | None = None, *, num_cpus: int | None = None) -> None:
    """Connect this process to a Ray cluster: ``address`` ``"auto"`` (the cluster ``ray start`` runs on this
    machine) or ``"HOST:PORT"`` (its head node); ``None``: a new local instance of ``num_cpus`` CPUs (Ray's
    default: all) whose workers run at nice :data:`RAY_WORKER_NICENESS`. Once connected, the ``"ray"`` backend runs
    its jobs there (already connected: nothing is done).
    """
    ray = _import_ray()
    if ray.is_initialized():
        return
    import logging

    options: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING}
    if address is None:
        ray.init(num_cpus=num_cpus, _system_config={"worker_niceness": RAY_WORKER_NICENESS}, **options)
    else:
        ray.init(address=address, **options)


def _ray_task(fn: JobFn, index: int, job: Any, progress: Any) -> Any:
    """One job in a Ray worker. Its reports go to the progress actor as the job's running total, at most every
    ``_RAY_REPORT_EVERY_S`` (without waiting), and its last one before the result (waited for, so the parent has
    it when the result arrives): a retried job starts its total again from 0, and the parent only counts what
    goes beyond the largest total it has seen of that job."""
    import ray

    total, sent, last = 0, 0, time.monotonic()

    def report(n: int) -> None:
        nonlocal total, sent, last
        total += int(n)
        if time.monotonic() - last >= _RAY_REPORT_EVERY_S:
            progress.post.remote(index, total)
            sent, last = total, time.monotonic()

    result = fn(job, report)
    if total > sent:
        ray.get(progress.post.remote(index, total))
    return result


def _run_ray(fn: JobFn, jobs: Sequence[Any], workers: int, events: Events, label: Callable[[Any], str]) -> None:
    """The jobs as Ray tasks, at most ``workers`` in flight (module docstring); the results and the progress
    polled from the parent. On any exception the tasks in flight are cancelled (their workers killed) before it
    propagates; a local instance started here is shut down."""
    ray = _import_ray()
    from ray.exceptions import RayTaskError

    owned = not ray.is_initialized()
    if owned:
        connect_ray(None, num_cpus=workers)
    progress = ray.remote(num_cpus=0)(_ProgressBoard).remote()
    task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(_ray_task)
    seen = [0] * len(jobs)  # the largest progress total reported by each job

    def drain() -> None:
        for index, total in ray.get(progress.take.remote()).items():
            if total > seen[index]:
                events.steps(total - seen[index])
                seen[index] = total

    in_flight: dict[Any, int] = {}
    pending = iter(range(len(jobs)))
    try:
        fn_ref = ray.put(fn)
        while True:
            while len(in_flight) < workers and (index := next(pending, None)) is not None:
                in_flight[task.remote(fn_ref, index, jobs[index], progress)] = index
            if not in_flight:
                break
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=_RAY_POLL_S)
            drain()
            for ref in ready:
                index = in_flight.pop(ref)
                job = jobs[index]
                try:
                    result = ray.get(ref)
                except RayTaskError as err:  # the job raised (the message holds the worker's traceback)
                    tb = str(err)
                    raise WorkerError(f"{label(job)} failed in a Ray worker:\n{tb}", job=job, traceback=tb) from None
                except ray.exceptions.RayError as err:  # its worker died more than RAY_RETRIES times, or Ray did
                    raise WorkerError(f"{label(job)} was lost on Ray after {RAY_RETRIES} retries: {err}",
                                      job=job) from None
                events.done(index, result)  # its last report was taken above: the task waited for it to land
    finally:
        for ref in in_flight:
            ray.cancel(ref, force=True)
        ray.kill(progress)
        if owned:
            ray.shutdown()


#: the backends by name (:data:`Backend`)
BACKENDS: dict[str, Backend] = {"inline": _run_inline, "process": _run_processes, "ray": _run_ray}


# ---------------------------------------------------------------------------------------------------- the runner
class _Progress:
    """The parent's side: results by index, callbacks, tqdm bars (the steps bar made at the first report)."""

    def __init__(self, jobs, on_result, on_progress, bars: bool, desc: str, unit: str, step_unit: str,
                 already_done: int) -> None:
        from tqdm import tqdm

        self._tqdm = tqdm
        self.jobs, self.on_result, self.on_progress = jobs, on_result, on_progress
        self.results: dict[int, Any] = {}
        self.bars, self.step_unit = bars, step_unit
        self.job_bar = tqdm(total=len(jobs) + already_done, initial=already_done, desc=desc, unit=unit,
                            position=0, disable=not bars)
        self.step_bar = None

    def steps(self, n: int) -> None:
        if self.step_bar is None:
            self.step_bar = self._tqdm(desc=f"{self.step_unit}s", unit=self.step_unit, position=1,
                                       disable=not self.bars)
        self.step_bar.update(n)
        if self.on_progress is not None:
            self.on_progress(n)

    def done(self, index: int, result: Any) -> None:
        self.results[index] = result
        if self.on_result is not None:
            self.on_result(self.jobs[index], result, len(self.results))
        self.job_bar.update(1)

    def close(self) -> None:
        if self.step_bar is not None:
            self.step_bar.close()
        self.job_bar.close()


def run_parallel(
    fn: JobFn,
    jobs: Sequence[Any],
    *,
    workers: int,
    on_result: Callable[[Any, Any, int], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
    desc: str = "jobs",
    unit: str = "job",
    step_unit: str = "step",
    label: Callable[[Any], str] | None = None,
    already_done: int = 0,
    progress: bool = True,
    backend: str = "auto",
) -> list[Any]:
    """Run ``fn(job, report)`` once per job on up to ``workers`` workers; the results in job order.

    Args:
        fn: a module-level function (picklable) computing a job's result from the job alone; ``report(n)``
            reports ``n`` units of progress (``step_unit``) to the parent.
        jobs: picklable jobs.
        workers: the number of workers (>= 1; no more are started than there are jobs).
        on_result: ``on_result(job, result, done)`` in the parent, in completion order; ``done`` counts the
            results so far. Print with :func:`echo` to keep the progress bars intact.
        on_progress: ``on_progress(n)`` in the parent for every report.
        desc, unit: the jobs bar's description and unit.
        step_unit: the unit of the steps bar (shown once a job reports).
        label: a job's name in error messages (default ``"job <job>"``).
        already_done: jobs done before this call (resumed work): the bar starts there.
        progress: show the tqdm bars (stderr).
        backend: ``"auto"``, ``"inline"``, ``"process"``, ``"ray"`` or another name of :data:`BACKENDS` (module
            docstring).

    Raises:
        WorkerError: a job raised (its traceback in the message) or a worker died; the other workers are
            terminated first.
        ValueError: ``workers`` < 1 or an unknown backend.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "auto":
        backend = "inline" if workers == 1 else "process"
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'auto' or one of {sorted(BACKENDS)}, got {backend!r}")
    jobs = list(jobs)
    if not jobs:
        return []
    if label is None:
        def label(job: Any) -> str:
            return f"job {job!r}"
    events = _Progress(jobs, on_result, on_progress, progress, desc, unit, step_unit, already_done)
    try:
        BACKENDS[backend](fn, jobs, min(workers, len(jobs)), events, label)
    finally:
        events.close()
    missing = [i for i in range(len(jobs)) if i not in events.results]
    if missing:
        raise WorkerError(f"the {backend} backend returned without the results of jobs {missing}")
    return [events.results[i] for i in range(len(jobs))]
