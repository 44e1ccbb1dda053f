"""The daemon's job runner (``noviced.jobs``): states, progress, outcomes, one job at a
time, cancellation and the history, with plain functions as the jobs' work."""

from __future__ import annotations

import threading
from typing import Any

import pytest

from noviced.bus import CommandError
from noviced.jobs import CANCELLED, DONE, ESTOPPED, FAILED, RUNNING, STOPPING, Job, JobRunner


@pytest.fixture
def runner():
    seen: list[tuple[int, str]] = []
    jobs = JobRunner(on_change=lambda job: seen.append((job.id, job.state)), history=3)
    jobs.seen = seen  # type: ignore[attr-defined]
    try:
        yield jobs
    finally:
        assert jobs.close(5.0), "the runner's thread did not end"


def test_a_job_runs_off_the_callers_thread_reports_progress_and_ends_done(runner):
    threads: list[str] = []

    def work(job: Job, progress: Any) -> dict[str, Any]:
        threads.append(threading.current_thread().name)
        for n in range(3):
            progress({"done": n + 1, "wanted": 3})
        return {"answer": 42}

    job = runner.submit("train", {"reaching": 8}, work)
    assert [m["done"] for m in job.follow(timeout=5)] == [1, 2, 3]
    assert job.wait(5) and job.state == DONE
    assert threads == ["noviced-jobs"]
    assert job.outcome == {"answer": 42, "ok": True}
    record = job.record()
    assert record["name"] == "train" and record["args"] == {"reaching": 8} and record["state"] == DONE
    assert record["progress"] == {"done": 3, "wanted": 3} and record["progress_count"] == 3
    assert record["started"] >= record["created"] and record["ended"] >= record["started"]
    assert record["outcome"] == {"answer": 42, "ok": True} and "error" not in record
    states = [state for job_id, state in runner.seen if job_id == job.id]
    assert states[0] == "queued" and RUNNING in states and states[-1] == DONE
    assert runner.current() is None and runner.latest() is job and runner.get(job.id) is job


def test_failures_end_failed_or_estopped_with_the_error_as_outcome(runner):
    def refuse(job: Job, progress: Any) -> dict[str, Any]:
        raise CommandError("dock_failed", "target not seen")

    def stopped(job: Job, progress: Any) -> dict[str, Any]:
        raise CommandError("estopped", "stopped by the e-stop")

    def buggy(job: Job, progress: Any) -> dict[str, Any]:
        raise ZeroDivisionError("oops")

    for work, state, code in ((refuse, FAILED, "dock_failed"), (stopped, ESTOPPED, "estopped"),
                              (buggy, FAILED, "internal")):
        job = runner.submit("dock", {}, work)
        assert job.wait(5)
        assert job.state == state and job.outcome["ok"] is False, job
        assert job.outcome["error"]["code"] == code and job.record()["error"]["code"] == code


def test_one_job_at_a_time_and_the_next_may_start_as_soon_as_one_is_done(runner):
    release = threading.Event()
    first = runner.submit("move", {"mm": 10}, lambda job, progress: release.wait(5) and {})
    with pytest.raises(CommandError) as refused:
        runner.submit("turn", {"deg": 5}, lambda job, progress: {})
    assert refused.value.code == "busy" and "move" in refused.value.message and str(first.id) in refused.value.message
    release.set()
    assert first.wait(5)
    # Done is announced only once the runner is free: no "busy" for a client told "done".
    for _ in range(20):
        job = runner.submit("turn", {"deg": 5}, lambda job, progress: {"turned": True})
        assert job.wait(5) and job.state == DONE


def test_cancel_stops_a_running_job_and_it_ends_cancelled_even_if_its_work_returns(runner):
    started, cancelled = threading.Event(), threading.Event()
    calls: list[int] = []

    def work(job: Job, progress: Any) -> dict[str, Any]:
        started.set()
        cancelled.wait(5)  # as a platform move that a STOP ends without an error
        return {"odometry": 1}

    def on_cancel(job: Job) -> None:
        calls.append(job.id)
        cancelled.set()

    job = runner.submit("move", {"mm": 1000}, work, on_cancel=on_cancel)
    assert started.wait(5)
    assert runner.cancel().state in (STOPPING, CANCELLED)
    assert runner.cancel(job.id) is job  # a second cancel changes nothing
    assert job.wait(5) and job.state == CANCELLED and calls == [job.id]
    assert job.outcome["error"]["code"] == "cancelled" and "cancelled by a client" in job.outcome["error"]["message"]
    assert (job.id, STOPPING) in runner.seen


def test_cancel_names_what_cannot_be_cancelled(runner):
    with pytest.raises(CommandError) as nothing:
        runner.cancel()
    assert nothing.value.code == "no_job"
    job = runner.submit("grip", {"mm": 5}, lambda job, progress: {})
    assert job.wait(5)
    with pytest.raises(CommandError) as ended:
        runner.cancel(job.id)
    assert ended.value.code == "no_job" and "done" in ended.value.message
    with pytest.raises(CommandError) as unknown:
        runner.cancel(999)
    assert unknown.value.code == "unknown_job"


def test_the_history_keeps_the_last_jobs(runner):
    jobs = []
    for n in range(5):
        jobs.append(runner.submit("turn", {"deg": n}, lambda job, progress: {}))
        assert jobs[-1].wait(5)
    assert [job.id for job in runner.history()] == [job.id for job in jobs[-3:]]
    assert runner.get(jobs[0].id) is None


def test_close_cancels_the_running_job_and_refuses_new_ones():
    cancelled = threading.Event()
    runner = JobRunner()
    job = runner.submit("train", {}, lambda job, progress: cancelled.wait(5) and {},
                        on_cancel=lambda job: cancelled.set())
    assert runner.close(5.0)
    assert job.state == CANCELLED and "shutting down" in job.outcome["error"]["message"]
    with pytest.raises(CommandError) as refused:
        runner.submit("dock", {}, lambda job, progress: {})
    assert refused.value.code == "shutting_down"
