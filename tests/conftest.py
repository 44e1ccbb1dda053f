"""Shared fixtures. Every test fails if it leaves a thread, a child process or a PTY behind.

``trained_store`` (session scope) trains the five networks from nothing once per run and
hands out the data directory it stored them in: the controller HIL tests and the daemon's
dock test each work on their own copy of it, so the two minutes of training are paid once.
Under pytest-xdist (``make test`` runs ``-n 2``) each worker is a session of its own: the
first worker to need the store trains it under a file lock in the run's shared temporary
directory, and the others wait for it and load the same store, so it is still trained once.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import pickle
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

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


# ---------------------------------------------------------------------------------------------
# --robot: the HIL suite on the rig (the default) or on the devices a configuration names
# ---------------------------------------------------------------------------------------------
ROBOT_BACKEND = "robot"  # the contract suites' name for the devices --robot=CONFIG names
SIM_ONLY = ("sim only (run it with --robot=sim): it builds the rig's emulators or world itself and reads "
            "their internals")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--robot", default="sim", metavar="sim|CONFIG.toml",
        help="sim (default): the HIL suite on the PyBullet rig and its emulators. CONFIG.toml: the devices "
             "that noviced configuration names (real hardware, or a rig started by hand): the contract "
             "suites run over them too, the tests marked hardware_safe run, the rest of the HIL suite is "
             "skipped, and so is every check that needs the rig's truth or an injected fault, each "
             "saying why")


def robot_config(config: pytest.Config) -> Path | None:
    """The configuration ``--robot`` names, or None for the rig."""
    value = config.getoption("--robot")
    return None if value == "sim" else Path(value)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hardware_safe: part of the HIL suite that also runs with "
                                       "--robot=CONFIG, on the devices it names")
    path = robot_config(config)
    if path is not None:
        from noviced import config as configuration

        try:
            configuration.load(path)  # strict: a wrong key fails here, naming it, before anything moves
        except (OSError, configuration.ConfigError) as exc:
            raise pytest.UsageError(f"--robot={path}: {exc}") from exc


def robot_section(config: pytest.Config, kind: str) -> dict[str, Any]:
    """The ``[devices.<kind>]`` table of the ``--robot`` configuration, as the registry opens it."""
    import tomllib

    path = robot_config(config)
    assert path is not None, "robot_section needs --robot=CONFIG"
    with open(path, "rb") as fh:
        section: dict[str, Any] = tomllib.load(fh).get("devices", {}).get(kind, {})
        return section


def contract_backends(config: pytest.Config, names: Iterable[str]) -> list[str]:
    """The backends a contract suite runs over: its own, and the --robot devices when given."""
    return sorted(names) + ([ROBOT_BACKEND] if robot_config(config) is not None else [])


def on_hardware_skip(what: str) -> None:
    """Skip a check that needs the rig (its truth, an injected fault) on --robot devices."""
    pytest.skip(f"truth check skipped on the --robot devices: {what}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """With ``--robot=CONFIG`` the HIL tests not marked ``hardware_safe`` are skipped (why is
    printed). Under xdist the tests marked ``slow`` (tens of seconds each) are handed out
    first, so that no worker is left running one of them alone at the end of the run. Xdist
    already runs a module's ungrouped tests in no fixed order across workers, so this
    reorders nothing that a serial run's order could be relied on for."""
    if robot_config(config) is not None:
        for item in items:
            if item.get_closest_marker("hil") and not item.get_closest_marker("hardware_safe"):
                item.add_marker(pytest.mark.skip(reason=SIM_ONLY))
    if os.environ.get("PYTEST_XDIST_WORKER") is not None:
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable


def _family(thread: threading.Thread) -> str:
    return re.sub(r"[-_]?\d+$", "", thread.name)


def _new_threads(before: set[threading.Thread]) -> list[threading.Thread]:
    """Threads started since ``before`` and still alive, less those that replaced one of
    ``before`` of the same family (name without its counter) that has ended since: a module's
    rig whose camera server got a new client connection in this test (a grabber reconnecting
    after a stall, its old connection's thread gone) has leaked nothing."""
    ended: dict[str, int] = {}
    for t in before:
        if not t.is_alive():
            ended[_family(t)] = ended.get(_family(t), 0) + 1
    leaked = []
    for t in threading.enumerate():
        if t in before or not t.is_alive():
            continue
        if ended.get(_family(t), 0) > 0:
            ended[_family(t)] -= 1
            continue
        leaked.append(t)
    return leaked


@pytest.fixture(autouse=True)
def no_leaks():
    threads_before = set(threading.enumerate())
    children_before = _child_pids()
    ptys_before = _pty_fds()
    yield
    deadline = time.monotonic() + 3.0
    while True:
        threads = _new_threads(threads_before)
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


# ---------------------------------------------------------------------------------------------
# The networks, trained once for the whole run
# ---------------------------------------------------------------------------------------------
TRAINING_SEED = 1  # the scene trained on: the standard table, the target in view from the start
TRAINING_REACHING_SAMPLES = 63  # the paper's middle size (8, 22, 63, 143)


@dataclasses.dataclass(frozen=True)
class TrainedStore:
    """A data directory holding all five networks trained from nothing on the rig.

    ``data_dir`` is shared by every test of the run: copy it (``copy_to``) before giving it
    to a controller or a daemon, which save into their data directory. ``fingerprint`` is
    the daemon's (``noviced.daemon.store_fingerprint`` of the default configuration), so a
    copy loads in ``noviced`` as it does in a ``Controller`` given that fingerprint.
    """

    data_dir: Path
    fingerprint: str
    reports: list[Any]  # noviced.training.TrainingReport, one per procedure
    started_empty: bool  # the data directory held no networks before training
    training_seed: int = TRAINING_SEED

    def copy_to(self, where: Path) -> Path:
        shutil.copytree(self.data_dir, where)
        return where


@pytest.fixture(scope="session")
def trained_store(tmp_path_factory) -> TrainedStore:
    """Train all five networks from an empty data directory, once per test run (about two
    minutes of wall time: the expensive part of the HIL suite), on an in-process rig through
    the real drivers. The rig, the drivers and the controller are closed again before the
    first test that asked for this starts, so no thread, child process or PTY of theirs
    outlives this fixture's set-up (the leak check snapshots after session fixtures).

    Under xdist every worker has its own session, so the store lives in the directory all
    workers share (the parent of each worker's base temporary directory, pytest-xdist's
    documented pattern) and an exclusive ``flock`` makes one worker train while the others
    wait; they then load the trained store's description the trainer left there."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return _train_store(tmp_path_factory.mktemp("trained-store"), tmp_path_factory.mktemp("training-rig"))
    shared = tmp_path_factory.getbasetemp().parent / "trained-store"
    shared.mkdir(exist_ok=True)
    described = shared / "store.pickle"
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if described.is_file():
            with open(described, "rb") as fh:
                return TrainedStore(**pickle.load(fh))
        # A fresh directory each try: a worker whose training failed may have left one half full.
        store = _train_store(Path(tempfile.mkdtemp(prefix="store-", dir=shared)),
                             tmp_path_factory.mktemp("training-rig"))
        partial = described.with_suffix(".partial")
        with open(partial, "wb") as fh:
            pickle.dump({f.name: getattr(store, f.name) for f in dataclasses.fields(store)}, fh)
        partial.rename(described)  # whole or absent, for a worker that reads it later
        return store


def _train_store(where: Path, rig_dir: Path) -> TrainedStore:
    # Imported here: most test modules need neither PyBullet nor the networks.
    from noviced import config as configuration
    from noviced.daemon import store_fingerprint
    from noviced.master import Controller, TrainingPlan
    from noviced.robot import open_robot
    from simrig.rig import Rig
    from simrig.scene import Scene

    data_dir = where / "data"
    fingerprint = store_fingerprint(configuration.default())
    with Rig(Scene.from_seed(TRAINING_SEED), time_scale=10.0, workdir=rig_dir) as rig:
        with open_robot(rig.info(), speed_pct=100) as robot:
            with Controller(robot, data_dir, fingerprint=fingerprint, seed=0) as controller:
                started_empty = not controller.load()
                assert started_empty, f"{data_dir} starts empty"
                reports = controller.train_all(TrainingPlan(reaching=TRAINING_REACHING_SAMPLES))
    assert (data_dir / "manifest.json").is_file(), "train_all stores what it trained"
    return TrainedStore(data_dir=data_dir, fingerprint=fingerprint, reports=reports, started_empty=started_empty)


# ---------------------------------------------------------------------------------------------
# A Zenoh client as the README tells a new user to write one
# ---------------------------------------------------------------------------------------------
class DefaultZenoh:
    """Zenoh sessions opened as the README says (client mode, the daemon's endpoint, no
    multicast scouting) whose queries keep every setting at Zenoh's default: ``get`` has no
    consolidation and no timeout argument. Closed when the test ends."""

    def __init__(self) -> None:
        self._sessions: list[Any] = []
        self._entities: list[Any] = []

    def open(self, endpoint: str) -> Any:
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(config)
        self._sessions.append(session)
        return session

    @staticmethod
    def get(session: Any, key: str, payload: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        """Every reply to a plain ``session.get``, decoded from JSON."""
        out = []
        for reply in session.get(key, payload=None if payload is None else json.dumps(payload)):
            sample = reply.ok if reply.ok is not None else reply.err
            out.append(json.loads(sample.payload.to_bytes()))
        return out

    def subscribe(self, session: Any, key: str) -> list[dict[str, Any]]:
        """The decoded samples on ``key``, as they arrive (a default subscriber)."""
        got: list[dict[str, Any]] = []
        self._entities.append(session.declare_subscriber(
            key, lambda sample: got.append(json.loads(sample.payload.to_bytes()))))
        return got

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        for session in self._sessions:
            session.close()


@pytest.fixture
def default_zenoh() -> Iterator[DefaultZenoh]:
    sessions = DefaultZenoh()
    try:
        yield sessions
    finally:
        sessions.close()
