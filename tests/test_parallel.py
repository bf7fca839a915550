"""g1_locomanip_env.parallel: the runner's contract (job order, errors with the worker's traceback, terminated
workers, progress in the parent) on its process backend, the same results inline, and on Ray (a local instance of
2 CPUs: the same results and progress, a failed job stops the run, a killed worker's job is retried once and
counted once)."""

import os
import time
from pathlib import Path

import pytest

from g1_locomanip_env.parallel import WorkerError, run_parallel


# ---------------------------------------------------------------------------------------------------- jobs
# module-level, so that the spawned workers can unpickle them (they import this module)
def _square(job: int, report) -> int:
    report(job)
    return job * job


def _wait_for(path: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} never appeared")
        time.sleep(0.01)


def _ordered(job: tuple[int, str], report) -> int:
    """Job 0 finishes only after the last job has started (on the other worker)."""
    index, flag = job
    if index == 0:
        _wait_for(Path(flag))
        time.sleep(0.3)  # the other worker's reports have been sent by now
    elif index == 3:
        Path(flag).touch()
    report(1)
    return index


def _sleep_or_fail(job: tuple[str, str], report) -> int:
    """``("sleep", pidfile)``: write the pid, sleep a minute; ``("fail", pidfile)``: raise once the sleeper is up;
    ``("quick", _)``: return at once."""
    kind, pidfile = job
    if kind == "quick":
        return 1
    if kind == "sleep":
        Path(pidfile).write_text(str(os.getpid()))
        time.sleep(60)
        return 0
    _wait_for(Path(pidfile))
    raise ValueError("boom from a job")


def _die(job: int, report) -> int:
    os._exit(3)


def _die_once(job: tuple[int, str], report) -> int:
    """Reports 5, then job 1's first attempt kills its worker process (a marker file says it did); then 5 more.
    Job 1 reports after more than the Ray task's report interval and dies after the parent's poll interval, so
    its first attempt's 5 reach the parent before the retry reports them again."""
    from g1_locomanip_env.parallel import _RAY_POLL_S, _RAY_REPORT_EVERY_S

    index, marker = job
    first = Path(f"{marker}.{index}")
    dying = index == 1 and not first.exists()
    if dying:
        time.sleep(_RAY_REPORT_EVERY_S + 0.1)
    report(5)
    if dying:
        time.sleep(_RAY_POLL_S + 0.5)
        first.touch()
        os.kill(os.getpid(), 9)
    report(5)
    return index


def _nice(job: int, report) -> int:
    return os.nice(0)


def _assert_gone(pid: int) -> None:
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


# ---------------------------------------------------------------------------------------------------- tests
def test_results_in_job_order_whatever_the_completion_order(tmp_path):
    flag = str(tmp_path / "go")
    finished: list[int] = []
    results = run_parallel(_ordered, [(i, flag) for i in range(4)], workers=2, progress=False, backend="process",
                           on_result=lambda job, result, done: finished.append(result))
    assert results == [0, 1, 2, 3]
    assert sorted(finished) == [0, 1, 2, 3] and finished.index(0) > finished.index(2)  # job 0 finished late


def test_results_do_not_depend_on_backend_or_workers():
    jobs = list(range(6))
    expected = [j * j for j in jobs]
    assert run_parallel(_square, jobs, workers=1, progress=False) == expected  # inline
    assert run_parallel(_square, jobs, workers=3, progress=False) == expected  # 3 processes


def test_progress_reports_reach_the_parent(capsys):
    reported: list[int] = []
    done: list[int] = []
    run_parallel(_square, [1, 2, 3, 4], workers=2, on_progress=reported.append, backend="process",
                 on_result=lambda job, result, n: done.append(n), desc="squares")
    assert sorted(reported) == [1, 2, 3, 4] and done == [1, 2, 3, 4]
    err = capsys.readouterr().err
    assert "squares: 100%" in err and "4/4" in err and "10step" in err  # the jobs bar and the steps bar


def test_a_failed_job_reports_its_traceback_and_the_other_workers_are_terminated(tmp_path):
    pidfile = str(tmp_path / "sleeper.pid")
    jobs = [("sleep", pidfile), ("fail", pidfile)]
    t0 = time.monotonic()
    with pytest.raises(WorkerError) as exc:
        run_parallel(_sleep_or_fail, jobs, workers=2, progress=False, label=lambda job: f"the {job[0]} job")
    assert time.monotonic() - t0 < 30  # the sleeper did not run to its end
    assert exc.value.job == jobs[1]
    message = str(exc.value)
    assert message.startswith("the fail job failed in a worker")
    assert "Traceback" in message and "ValueError: boom from a job" in message and "_sleep_or_fail" in message
    assert exc.value.traceback in message
    _assert_gone(int(Path(pidfile).read_text()))


def test_inline_errors_are_worker_errors_too():
    with pytest.raises(WorkerError, match="ValueError: boom from a job") as exc:
        run_parallel(_sleep_or_fail, [("fail", __file__)], workers=1, progress=False)
    assert exc.value.job == ("fail", __file__)


def test_a_dead_worker_is_reported_with_its_job():
    with pytest.raises(WorkerError, match=r"died with exit code 3 while running job 7") as exc:
        run_parallel(_die, [7], workers=1, progress=False, backend="process")
    assert exc.value.job == 7


def test_an_exception_in_the_parent_terminates_the_workers_first(tmp_path):
    """As on Ctrl-C: the parent's KeyboardInterrupt propagates once the workers are gone."""
    pidfile = tmp_path / "sleeper.pid"

    def interrupt(job, result, done):
        _wait_for(pidfile)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_parallel(_sleep_or_fail, [("sleep", str(pidfile)), ("quick", "")], workers=2, progress=False,
                     on_result=interrupt, backend="process")
    _assert_gone(int(pidfile.read_text()))


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        run_parallel(_square, [1], workers=0)
    with pytest.raises(ValueError, match="backend must be 'auto' or one of"):
        run_parallel(_square, [1], workers=1, backend="dask")
    assert run_parallel(_square, [], workers=2) == []


# ---------------------------------------------------------------------------------------------------- ray
def test_ray_gives_the_results_and_progress_of_the_processes(ray_local, capsys):
    reported: list[int] = []
    done: list[int] = []
    jobs = [1, 2, 3, 4, 5]
    results = run_parallel(_square, jobs, workers=2, backend="ray", on_progress=reported.append,
                           on_result=lambda job, result, n: done.append(n), desc="squares")
    assert results == run_parallel(_square, jobs, workers=2, progress=False, backend="process") == [1, 4, 9, 16, 25]
    assert sum(reported) == 15 and done == [1, 2, 3, 4, 5]
    err = capsys.readouterr().err
    assert "squares: 100%" in err and "5/5" in err and "15step" in err


def test_ray_workers_of_a_local_instance_run_at_the_niceness_of_the_processes(ray_local):
    """Ray's default worker niceness (15) lets every nice-0 process preempt an episode; the local instance that
    connect_ray starts sets it to RAY_WORKER_NICENESS (0), the niceness of the process backend's workers here."""
    from g1_locomanip_env.parallel import RAY_WORKER_NICENESS

    assert run_parallel(_nice, [0, 1], workers=2, backend="ray", progress=False) == [RAY_WORKER_NICENESS] * 2
    assert run_parallel(_nice, [0, 1], workers=2, backend="process", progress=False) == [os.nice(0)] * 2


def test_ray_a_killed_worker_loses_no_job_and_duplicates_none(ray_local, tmp_path):
    marker = str(tmp_path / "killed")
    reported: list[int] = []
    finished: list[int] = []
    jobs = [(i, marker) for i in range(4)]
    results = run_parallel(_die_once, jobs, workers=2, backend="ray", progress=False, on_progress=reported.append,
                           on_result=lambda job, result, n: finished.append(result))
    assert Path(f"{marker}.1").exists()  # job 1's first worker was killed
    assert results == [0, 1, 2, 3] and sorted(finished) == [0, 1, 2, 3]  # each result once
    # job 1's killed attempt reported 5, its retry 5 then 10 (5 more counted); the others 10 each at their end. On a
    # loaded machine the kill can come before the attempt's 5 reached the parent (seen with two busy cores): then the
    # retry's 10 is job 1's only report. Either way the steps add up to the work done, each counted once.
    assert sorted(reported) in ([5, 5, 10, 10, 10], [10, 10, 10, 10]) and sum(reported) == 40


def test_ray_a_failed_job_stops_the_run_with_its_traceback(ray_local, tmp_path):
    pidfile = str(tmp_path / "sleeper.pid")
    jobs = [("sleep", pidfile), ("fail", pidfile)]
    t0 = time.monotonic()
    with pytest.raises(WorkerError) as exc:
        run_parallel(_sleep_or_fail, jobs, workers=2, backend="ray", progress=False,
                     label=lambda job: f"the {job[0]} job")
    assert time.monotonic() - t0 < 30  # the sleeper was cancelled, not waited for
    assert exc.value.job == jobs[1]
    message = str(exc.value)
    assert message.startswith("the fail job failed in a Ray worker")
    assert "ValueError: boom from a job" in message and "_sleep_or_fail" in message
