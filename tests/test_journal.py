"""The sample journal (noviced.journal) with the store: every training-set change survives a
crash, replay reproduces the sets exactly, a torn or damaged journal loses no more than it
must and is never deleted, and kill -9 at random moments (50 times) loses at most the sample
being written."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from noviced.journal import JOURNAL, SampleJournal
from noviced.nets import Network, centering_net, reaching_net
from noviced.store import NoStoredState, Store

FP = "f" * 64


def _nets() -> list[Network]:
    return [reaching_net(), centering_net()]


def _take_samples(nets: list[Network], rng: np.random.Generator, n: int) -> None:
    reaching, centering = nets
    for _ in range(n):
        reaching.add(rng.uniform(0, 255, 4), [rng.uniform(-25, 25), rng.uniform(20, 80), rng.uniform(-110, -40)],
                     source="sweep")
        centering.add(rng.uniform(-120, 120, 2), [rng.uniform(-20, 20)], source="turn")


def _same_sets(a: list[Network], b: list[Network]) -> None:
    for left, right in zip(a, b):
        x, y = left.training_set.arrays(), right.training_set.arrays()
        for key in ("x", "y", "source", "stamp", "time", "next_stamp", "version"):
            assert np.array_equal(x[key], y[key]), (left.name, key)


def _recovered(directory: Path) -> tuple[list[Network], object]:
    """What a restart gets: the saved snapshot (or fresh networks) plus the journal."""
    store = Store(directory, FP)
    nets = _nets()
    try:
        loaded = store.load()
        nets = [loaded[net.name] for net in nets]
    except NoStoredState:
        pass
    replay = store.journal.replay(nets)
    store.journal.close()
    return nets, replay


def test_samples_never_saved_are_replayed_exactly(tmp_path):
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    _take_samples(nets, np.random.default_rng(1), 30)
    nets[0].training_set.discard_near(nets[0].training_set.x[3], 0.2)
    nets[1].training_set.discard_older_than(10)
    store.journal.close()  # a crash: no save ever happened
    again, replay = _recovered(tmp_path)
    assert replay.applied == nets[0].training_set.version + nets[1].training_set.version and not replay.problems
    _same_sets(nets, again)


def test_after_a_save_only_the_newer_changes_stay_in_the_journal(tmp_path):
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    rng = np.random.default_rng(2)
    _take_samples(nets, rng, 20)
    store.save(nets)
    assert (tmp_path / JOURNAL).read_text().count("\n") == 1  # the header: the save holds every sample
    _take_samples(nets, rng, 5)
    assert (tmp_path / JOURNAL).read_text().count("\n") == 11
    store.journal.close()
    again, replay = _recovered(tmp_path)
    assert replay.applied == 10 and replay.skipped == 0
    _same_sets(nets, again)


def test_records_the_snapshot_already_holds_are_skipped(tmp_path):
    """A save reads the versions before it serializes, so samples taken meanwhile are in both
    the snapshot and the journal: replaying them must not add them twice."""
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    _take_samples(nets, np.random.default_rng(3), 12)
    lines = (tmp_path / JOURNAL).read_bytes()
    store.save(nets)
    (tmp_path / JOURNAL).write_bytes(lines)  # as if all 24 changes were taken during the save
    store.journal.close()
    again, replay = _recovered(tmp_path)
    assert replay.applied == 0 and replay.skipped == 24
    _same_sets(nets, again)


def test_a_torn_last_record_is_the_only_loss_and_the_journal_goes_on(tmp_path):
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    _take_samples(nets, np.random.default_rng(4), 10)
    store.journal.close()
    path = tmp_path / JOURNAL
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # the crash came 7 bytes before the last record was whole
    again, replay = _recovered(tmp_path)
    assert replay.torn and replay.applied == 19 and not replay.problems
    assert len(again[0].training_set) == 10 and len(again[1].training_set) == 9
    # recording goes on from the recovered state, and a later restart sees every record
    store = Store(tmp_path, FP)
    store.journal.attach(again)
    _take_samples(again, np.random.default_rng(5), 2)
    store.journal.close()
    final, replay = _recovered(tmp_path)
    assert not replay.torn and not replay.problems and replay.applied == 23
    _same_sets(again, final)


def test_a_damaged_record_stops_the_replay_there_and_the_journal_is_kept_aside(tmp_path):
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    _take_samples(nets, np.random.default_rng(6), 10)
    store.journal.close()
    path = tmp_path / JOURNAL
    lines = path.read_bytes().split(b"\n")
    lines[6] = lines[6].replace(b'"turn"', b'"tune"')  # line 7 of the file: its checksum no longer matches
    damaged = b"\n".join(lines)
    path.write_bytes(damaged)
    _again, replay = _recovered(tmp_path)
    assert replay.applied == 5 and "line 7" in replay.problems[0] and "checksum mismatch" in replay.problems[0]
    kept = list(tmp_path.glob(f"{JOURNAL}.damaged-*"))
    assert len(kept) == 1 and kept[0].read_bytes() == damaged and not path.exists()


def test_a_journal_of_another_configuration_is_not_replayed(tmp_path):
    journal = SampleJournal(tmp_path, "a" * 64)
    nets = _nets()
    journal.attach(nets)
    _take_samples(nets, np.random.default_rng(7), 3)
    journal.close()
    again, replay = _recovered(tmp_path)
    assert replay.applied == 0 and "configuration aaaaaaaaaaaa" in replay.problems[0]
    assert len(again[0].training_set) == 0 and list(tmp_path.glob(f"{JOURNAL}.damaged-*"))


def test_saving_networks_the_journal_was_not_replayed_into_sets_it_aside(tmp_path):
    store = Store(tmp_path, FP)
    nets = _nets()
    store.journal.attach(nets)
    _take_samples(nets, np.random.default_rng(8), 4)
    store.journal.close()
    other = Store(tmp_path, FP)
    others = _nets()  # never replayed: the journal's records are not theirs
    _take_samples(others, np.random.default_rng(9), 2)
    other.save(others)
    assert not (tmp_path / JOURNAL).exists() and len(list(tmp_path.glob(f"{JOURNAL}.superseded-*"))) == 1
    again, replay = _recovered(tmp_path)
    assert replay.applied == 0
    _same_sets(others, again)


def test_an_unwritable_journal_is_reported_and_sampling_goes_on(tmp_path):
    (tmp_path / "data").write_text("not a directory")
    journal = SampleJournal(tmp_path / "data", FP)
    nets = _nets()
    journal.attach(nets)
    _take_samples(nets, np.random.default_rng(10), 2)
    assert len(nets[0].training_set) == 2 and journal.error and journal.records_written == 0


_SAMPLING_LOOP = textwrap.dedent(
    """
    import sys
    import numpy as np
    from noviced.nets import centering_net, reaching_net
    from noviced.store import NoStoredState, Store

    directory, fp, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rng = np.random.default_rng(seed)
    store = Store(directory, fp)
    nets = [reaching_net(), centering_net()]
    try:
        loaded = store.load()
        nets = [loaded[net.name] for net in nets]
    except NoStoredState:
        pass
    store.journal.replay(nets)
    store.journal.attach(nets)
    print("start", nets[0].training_set.version, nets[1].training_set.version, flush=True)
    taken = 0
    while True:
        nets[0].add(rng.uniform(0, 255, 4), [rng.uniform(-25, 25), rng.uniform(20, 80), rng.uniform(-110, -40)])
        nets[1].add(rng.uniform(-120, 120, 2), [rng.uniform(-20, 20)])
        taken += 1
        # each add returned: both changes are durable (the "ack" a client would be given)
        print("ack", nets[0].training_set.version, nets[1].training_set.version, flush=True)
        if taken % 7 == 0:
            nets[0].train(2, rng)
            store.save(nets)
    """
)


@pytest.mark.slow
def test_kill_9_at_random_moments_loses_at_most_the_sample_being_written(tmp_path):
    directory = tmp_path / "data"
    rng = np.random.default_rng(11)
    stored = (0, 0)
    restarts_from_a_save = 0
    for attempt in range(50):
        child = subprocess.Popen([sys.executable, "-c", _SAMPLING_LOOP, str(directory), FP, str(attempt)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            start = child.stdout.readline().split()
            assert start and start[0] == "start", child.stderr.read()
            assert (int(start[1]), int(start[2])) == stored, attempt  # it resumes from exactly what is stored
            acks = []
            for _ in range(int(rng.integers(1, 30))):
                acks.append(child.stdout.readline().split())
                assert acks[-1][:1] == ["ack"], child.stderr.read()
            child.send_signal(signal.SIGKILL)
            child.wait()
            # and every acknowledgement it printed before it died, read to the end of the pipe
            acks += [line.split() for line in child.stdout.read().splitlines() if line.startswith("ack")]
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            child.stdout.close()
            child.stderr.close()
        assert child.returncode == -signal.SIGKILL
        acked = (int(acks[-1][1]), int(acks[-1][2])) if acks else stored
        restarts_from_a_save += Store(directory, FP).exists()
        nets, replay = _recovered(directory)
        assert not replay.problems, replay.problems
        stored = (nets[0].training_set.version, nets[1].training_set.version)
        # Nothing acknowledged is lost; beyond that only the sample in flight when it died
        # (each step changes both sets, then acknowledges: one change per set at most).
        assert all(0 <= s - a <= 1 for a, s in zip(acked, stored)), (attempt, acked, stored)
    assert restarts_from_a_save > 40  # saves happened between the kills: snapshot + journal exercised


def test_the_controller_loads_replays_and_a_trial_on_a_copy_leaves_the_store_as_it_was(tmp_path):
    """Controller.load = saved state + journal. A trial that must not change the stored state
    (a perturbed camera, say) runs on a throwaway copy of the data directory: it loads and
    learns as any controller does, its samples go to the copy's journal, and the next loader
    of the original finds it as it was."""
    import shutil

    from noviced.master import Controller
    from noviced.robot import Robot
    from noviced.vision import Vision

    store, scratch = tmp_path / "store", tmp_path / "trial"
    robot = Robot(base=None, arm=None, cameras=None, vision=Vision())  # type: ignore[arg-type]
    with Controller(robot, store, fingerprint=FP, seed=0, learn=False) as first:
        first.nets.reaching.add([10, 20, 30, 40], [0, 60, -80], source="sweep")
        first.save()
        first.nets.reaching.add([110, 120, 130, 140], [1, 61, -79], source="online")  # journaled only
    shutil.copytree(store, scratch)
    with Controller(robot, scratch, fingerprint=FP, seed=0, learn=False) as trial:
        assert trial.load() and len(trial.nets.reaching.training_set) == 2
        assert trial.recovered is not None and trial.recovered.applied == 1
        trial.nets.reaching.add([200, 100, 210, 100], [20, 40, -50], source="online")
    with Controller(robot, store, fingerprint=FP, seed=0, learn=False) as later:
        assert later.load() and len(later.nets.reaching.training_set) == 2
    with Controller(robot, scratch, fingerprint=FP, seed=0, learn=False) as trial_again:
        assert trial_again.load() and len(trial_again.nets.reaching.training_set) == 3  # the trial's own
