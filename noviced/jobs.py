"""The daemon's job runner: one thread of its own that runs the jobs (``dock``, ``train``, the
single operations, the manual motions) one at a time, off the transport's threads, with
explicit states and a history.

A job is ``queued`` when accepted, ``running`` on the runner's thread, ``stopping`` once a
cancel (or the e-stop) has asked it to end, and ends ``done``, ``failed``, ``estopped`` or
``cancelled``. Its outcome is the final reply a waiting client gets (``{"ok": true, ...}`` or
``{"ok": false, "error": {...}}``); it stays in the history (the last ``history`` jobs) so a
client that did not wait can fetch it. One job at a time: another is refused ``busy`` while
one is queued or running. Every change of state, and every progress message, is reported to
``on_change`` (the daemon publishes it).
"""

from __future__ import annotations

import collections
import functools
import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from noviced.bus import CommandError

log = logging.getLogger(__name__)

QUEUED, RUNNING, STOPPING = "queued", "running", "stopping"
DONE, FAILED, ESTOPPED, CANCELLED = "done", "failed", "estopped", "cancelled"
STATES = (QUEUED, RUNNING, STOPPING, DONE, FAILED, ESTOPPED, CANCELLED)
ENDED = frozenset({DONE, FAILED, ESTOPPED, CANCELLED})
# How a job that raised CommandError(code) ends.
_ENDING = {"estopped": ESTOPPED, "cancelled": CANCELLED}

Work = Callable[["Job", Callable[[Mapping[str, Any]], None]], Mapping[str, Any]]


@dataclass
class Job:
    """One job: what was asked, where it is, and how it ended."""

    id: int
    name: str
    args: dict[str, Any]
    state: str = QUEUED
    created: float = field(default_factory=time.time)  # wall clock, as every time here
    started: float | None = None
    ended: float | None = None
    progress: list[dict[str, Any]] = field(default_factory=list)
    outcome: dict[str, Any] | None = None
    cancel_reason: str | None = None
    _changed: threading.Condition = field(default_factory=threading.Condition, repr=False)

    @property
    def cancel_requested(self) -> bool:
        return self.cancel_reason is not None

    def record(self, outcome: bool = True) -> dict[str, Any]:
        """The job as JSON: id, name, args, state, times, the last progress message and,
        with ``outcome``, the final reply once it has ended."""
        with self._changed:
            out: dict[str, Any] = {"id": self.id, "name": self.name, "args": self.args, "state": self.state,
                                   "created": self.created, "started": self.started, "ended": self.ended,
                                   "progress_count": len(self.progress),
                                   "progress": self.progress[-1] if self.progress else None}
            if self.cancel_reason is not None:
                out["cancel_reason"] = self.cancel_reason
            if self.outcome is not None:
                error = self.outcome.get("error")
                if error is not None:
                    out["error"] = error
                if outcome:
                    out["outcome"] = self.outcome
        return out

    def follow(self, timeout: float | None = None) -> Iterator[dict[str, Any]]:
        """Each progress message in order, from the first, as they come; returns once the
        job has ended (or ``timeout`` seconds passed with nothing new)."""
        seen = 0
        while True:
            with self._changed:
                if not self._changed.wait_for(functools.partial(self._news, seen), timeout):
                    return
                fresh = self.progress[seen:]
                ended = self.state in ENDED
            yield from fresh
            seen += len(fresh)
            if ended and not fresh:
                return

    def _news(self, seen: int) -> bool:
        return len(self.progress) > seen or self.state in ENDED

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the job has ended; whether it has."""
        with self._changed:
            return self._changed.wait_for(lambda: self.state in ENDED, timeout)

    def _set(self, **changes: Any) -> None:
        with self._changed:
            for name, value in changes.items():
                setattr(self, name, value)
            self._changed.notify_all()


class JobRunner:
    """Runs one job at a time on a thread of its own; keeps the last ``history`` jobs."""

    def __init__(self, on_change: Callable[[Job], None] = lambda _job: None, history: int = 20) -> None:
        self._on_change = on_change
        self._lock = threading.Lock()
        self._history: collections.deque[Job] = collections.deque(maxlen=history)
        self._next_id = 1
        self._current: Job | None = None
        self._pending: tuple[Job, Work, Callable[[Job], None]] | None = None
        self._wake = threading.Condition(self._lock)
        self._cancellers: dict[int, Callable[[Job], None]] = {}
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="noviced-jobs", daemon=True)
        self._thread.start()

    # -- what the daemon asks ---------------------------------------------------------------
    def submit(self, name: str, args: Mapping[str, Any], work: Work,
               on_cancel: Callable[[Job], None] = lambda _job: None) -> Job:
        """Queue ``work(job, progress)``; its returned dict is the job's result. Raises
        :class:`CommandError` ``busy`` while another job is queued or running, and
        ``shutting_down`` once the runner is closing. ``on_cancel(job)`` is called (on the
        canceller's thread) when the job is cancelled while running: it must make the work
        end soon (the daemon holds and stops the devices)."""
        with self._lock:
            if self._closed:
                raise CommandError("shutting_down", "the daemon is stopping: no new jobs")
            busy = self._current
            if busy is not None:
                raise CommandError("busy", f"another job is {busy.state}: {busy.name} (job {busy.id})")
            job = Job(self._next_id, name, dict(args))
            self._next_id += 1
            self._current = job
            self._history.append(job)
            self._pending = (job, work, on_cancel)
            self._wake.notify_all()
        self._changed(job)
        return job

    def cancel(self, job_id: int | None = None, reason: str = "cancelled by a client") -> Job:
        """Ask the current job (or job ``job_id``, if it is the current one) to end. A queued
        job ends at once; a running one goes ``stopping`` and its ``on_cancel`` is called.
        Raises ``no_job`` (nothing queued or running) or ``unknown_job``."""
        with self._lock:
            job = self._current
            if job_id is not None and (job is None or job.id != job_id):
                known = next((j for j in self._history if j.id == job_id), None)
                if known is None:
                    raise CommandError("unknown_job", f"no job {job_id} in the history")
                raise CommandError("no_job", f"job {job_id} ({known.name}) has already ended: {known.state}")
            if job is None:
                raise CommandError("no_job", "no job is queued or running")
            pending = self._pending
            if pending is not None and pending[0] is job:
                # Never started: it ends here, and the runner will not run it.
                self._pending = None
                self._current = None
                job._set(cancel_reason=reason, state=CANCELLED, ended=time.time(),
                         outcome=_failure("cancelled", f"{job.name} was cancelled before it started ({reason})"))
                on_cancel = None
            else:
                if job.cancel_requested:
                    return job
                job._set(cancel_reason=reason, state=STOPPING)
                on_cancel = self._cancellers.get(job.id)
        self._changed(job)
        if on_cancel is not None:
            try:
                on_cancel(job)
            except Exception:
                log.exception("cancelling job %d (%s)", job.id, job.name)
        return job

    def current(self) -> Job | None:
        """The queued or running job, if any."""
        with self._lock:
            return self._current

    def latest(self) -> Job | None:
        """The current job, else the last one that ended."""
        with self._lock:
            return self._history[-1] if self._history else None

    def get(self, job_id: int) -> Job | None:
        with self._lock:
            return next((job for job in self._history if job.id == job_id), None)

    def history(self) -> list[Job]:
        """The kept jobs, oldest first."""
        with self._lock:
            return list(self._history)

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._current is not None

    def close(self, timeout: float = 10.0) -> bool:
        """Refuse new jobs, cancel the current one (``reason``: shutting down), wait for it
        and the runner's thread; whether both ended within ``timeout``."""
        with self._lock:
            self._closed = True
            self._wake.notify_all()
            current = self._current
        if current is not None:
            try:
                self.cancel(current.id, reason="the daemon is shutting down")
            except CommandError:
                pass  # it ended meanwhile
        self._thread.join(timeout)
        return not self._thread.is_alive()

    # -- the runner's thread ----------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            with self._lock:
                self._wake.wait_for(lambda: self._pending is not None or self._closed)
                if self._pending is None:
                    return  # closed, nothing left
                job, work, on_cancel = self._pending
                self._pending = None
                self._cancellers[job.id] = on_cancel
                job._set(state=RUNNING, started=time.time())
            self._changed(job)
            outcome, state = self._run(job, work)
            with self._lock:
                # Free before the end is announced: a client told "done" may submit at once.
                self._cancellers.pop(job.id, None)
                self._current = None
                job._set(outcome=outcome, state=state, ended=time.time())
            log.info("job %d (%s) %s", job.id, job.name, state)
            self._changed(job)

    def _run(self, job: Job, work: Work) -> tuple[dict[str, Any], str]:
        def progress(message: Mapping[str, Any]) -> None:
            with job._changed:
                job.progress.append(dict(message))
                job._changed.notify_all()
            self._changed(job)

        try:
            result = dict(work(job, progress))
            if job.cancel_requested:
                # A motion a cancel stopped can end without an error: the job did not finish.
                raise CommandError("cancelled", f"{job.name} was cancelled ({job.cancel_reason})")
            outcome, state = {**result, "ok": True}, DONE
        except CommandError as exc:
            outcome, state = _failure(exc.code, exc.message), _ENDING.get(exc.code, FAILED)
        except Exception as exc:
            log.exception("job %d (%s) raised", job.id, job.name)
            outcome, state = _failure("internal", f"{type(exc).__name__}: {exc}"), FAILED
        return outcome, state

    def _changed(self, job: Job) -> None:
        try:
            self._on_change(job)
        except Exception:
            log.exception("reporting job %d", job.id)


def _failure(code: str, message: str) -> dict[str, Any]:
    return {"ok": False, "error": {"code": code, "message": message}}
