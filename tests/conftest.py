"""Shared fixtures. Every test fails if it leaves a thread, a child process or a PTY behind."""

from __future__ import annotations

import os
import threading
import time

import pytest


def _child_pids() -> set[int]:
    me = str(os.getpid())
    children = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except OSError:
            continue
        # fields[0] is the state, fields[1] the parent pid; zombies count as left behind too.
        if fields[1].decode() == me:
            children.add(int(entry))
    return children


def _pty_fds() -> set[str]:
    found = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/dev/pts/") or target == "/dev/ptmx":
            found.add(f"{fd}->{target}")
    return found


@pytest.fixture(autouse=True)
def no_leaks():
    threads_before = set(threading.enumerate())
    children_before = _child_pids()
    ptys_before = _pty_fds()
    yield
    deadline = time.monotonic() + 3.0
    while True:
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        children = _child_pids() - children_before
        ptys = _pty_fds() - ptys_before
        if not (threads or children or ptys) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    problems = []
    if threads:
        problems.append(f"threads left running: {[t.name for t in threads]}")
    if children:
        problems.append(f"child processes left behind: {sorted(children)}")
    if ptys:
        problems.append(f"PTY file descriptors left open: {sorted(ptys)}")
    if problems:
        pytest.fail("; ".join(problems), pytrace=False)
