"""The persistent store (noviced.store): round trip, damaged files, fingerprints, crashes, fuzzing."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from noviced import store as store_module
from noviced.nets import (
    NetOptions,
    Network,
    approaching_net,
    centering_gaussian_net,
    centering_net,
    reaching_net,
)
from noviced.store import (
    MANIFEST,
    CorruptStore,
    FingerprintMismatch,
    NoStoredState,
    Store,
    StoreError,
    fingerprint,
)

CONFIG = {
    "robot": "novice",
    "arm": {"port": "/dev/ttyS1", "joint_limits_deg": [[-175, 175], [-90, 110], [-110, 110]]},
    "cameras": {"left": "/dev/video0", "right": "/dev/video2", "width": 256, "height": 240},
}
FP = fingerprint(CONFIG)


def _trained_networks(seed: int = 0) -> dict[str, Network]:
    rng = np.random.default_rng(seed)
    nets = {
        "reaching": reaching_net(),
        "centering": centering_net(),
        "centering_gaussian": centering_gaussian_net(),
        "approaching": approaching_net(options=NetOptions(ensemble=2)),
    }
    for _ in range(40):
        nets["reaching"].add(rng.uniform(0, 255, 4),
                             [rng.uniform(-25, 25), rng.uniform(20, 80), rng.uniform(-110, -40)], "sweep")
        d = rng.uniform(-120, 120, 2)
        nets["centering"].add(d, [float(np.clip(-0.1 * d.sum(), -20, 20))], "turn")
        nets["centering_gaussian"].add(d, [float(np.clip(-0.1 * d.sum(), -20, 20))], "turn")
        e = rng.uniform(0, 239, 2)
        nets["approaching"].add(e, [float(e.mean() < 150)], "drive")
    for net in nets.values():
        net.train(300, rng)
    return nets


def _probe(net: Network) -> np.ndarray:
    lo, hi = net.in_scaler.lo, net.in_scaler.hi
    return lo + (hi - lo) * np.linspace(0.1, 0.9, 5)[:, None]


def _network_file(directory: Path, name: str) -> Path:
    body = json.loads((directory / MANIFEST).read_text())["body"]
    return directory / body["networks"][name]["file"]


def _rewrite_network(directory: Path, name: str, data: bytes) -> None:
    """Replace a network's file by ``data`` and fix the manifest to match (checksums valid)."""
    manifest = json.loads((directory / MANIFEST).read_text())
    body = manifest["body"]
    entry = body["networks"][name]
    (directory / entry["file"]).unlink()
    digest = hashlib.sha256(data).hexdigest()
    entry.update(file=f"{name}-{digest[:16]}.npz", sha256=digest, bytes=len(data))
    (directory / entry["file"]).write_bytes(data)
    manifest["sha256"] = store_module._manifest_digest(body)
    (directory / MANIFEST).write_text(json.dumps(manifest))


@pytest.fixture()
def saved(tmp_path: Path) -> tuple[Path, dict[str, Network]]:
    nets = _trained_networks()
    Store(tmp_path, FP).save(nets)
    return tmp_path, nets


# --------------------------------------------------------------------------------------
# Round trip
# --------------------------------------------------------------------------------------


def test_round_trip_keeps_weights_sets_scalers_and_versions(saved):
    directory, nets = saved
    store = Store(directory, FP)
    assert store.exists()
    loaded = store.load()
    assert set(loaded) == set(nets)
    for name, net in nets.items():
        again = loaded[name]
        assert again.sizes == net.sizes and again.version == net.version
        assert again.steps_trained == net.steps_trained
        assert again.predict(_probe(net)) == pytest.approx(net.predict(_probe(net)), abs=0)
        assert np.array_equal(again.training_set.x, net.training_set.x)
        assert np.array_equal(again.training_set.y, net.training_set.y)
        assert list(again.training_set.sources) == list(net.training_set.sources)
        assert again.in_scaler.state() == net.in_scaler.state() and again.out_code.state() == net.out_code.state()
        assert again.options == net.options
        assert again.members[0].weight_deltas[0] == pytest.approx(net.members[0].weight_deltas[0], abs=0)
    body = store.manifest()
    assert body["fingerprint"] == FP and body["generation"] == 1
    assert body["networks"]["reaching"]["samples"] == len(nets["reaching"].training_set)
    assert body["networks"]["reaching"]["version"] == nets["reaching"].version
    # a loaded network trains on from where it was
    loaded["reaching"].train(10, np.random.default_rng(0))
    assert loaded["reaching"].version == nets["reaching"].version + 1


def test_load_of_a_subset(saved):
    directory, _ = saved
    assert set(Store(directory).load(FP, names=["centering"])) == {"centering"}
    with pytest.raises(NoStoredState, match="adjusting"):
        Store(directory).load(FP, names=["adjusting"])


def test_empty_directory_has_nothing_to_load(tmp_path):
    store = Store(tmp_path / "not-yet", FP)
    assert not store.exists()
    with pytest.raises(NoStoredState, match="no stored state"):
        store.load()


def test_save_replaces_files_and_removes_the_old_generation(saved):
    directory, nets = saved
    store = Store(directory, FP)
    first = {p.name for p in directory.glob("*.npz")}
    nets["reaching"].train(50, np.random.default_rng(1))
    (directory / ".tmp-leftover-of-a-crash").write_bytes(b"junk")
    (directory / "reaching-0123456789abcdef.npz").write_bytes(b"orphan of a crashed save")
    body = store.save(nets)
    second = {p.name for p in directory.glob("*.npz")}
    assert body["generation"] == 2
    assert len(second) == len(nets)
    changed = first - second
    assert len(changed) == 1 and changed.pop().startswith("reaching-")  # unchanged networks keep their file
    assert not list(directory.glob(".tmp-*"))
    assert store.load()["reaching"].version == nets["reaching"].version


def test_a_failing_save_leaves_the_previous_state(saved, monkeypatch):
    directory, nets = saved
    store = Store(directory, FP)
    nets["reaching"].train(50, np.random.default_rng(2))
    real_replace = os.replace

    def failing_replace(src, dst):
        if str(dst).endswith(MANIFEST):
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(StoreError, match="previous state is intact"):
        store.save(nets)
    monkeypatch.setattr(os, "replace", real_replace)
    assert store.manifest()["generation"] == 1
    assert store.load()["reaching"].version < nets["reaching"].version
    assert not list(directory.glob(".tmp-*"))


def test_save_and_load_need_a_fingerprint(tmp_path):
    with pytest.raises(StoreError, match="fingerprint"):
        Store(tmp_path).save([centering_net()])
    Store(tmp_path).save([centering_net()], FP)
    with pytest.raises(StoreError, match="fingerprint"):
        Store(tmp_path).load()
    assert set(Store(tmp_path).load(adopt=True)) == {"centering"}


# --------------------------------------------------------------------------------------
# Damaged stores
# --------------------------------------------------------------------------------------


def test_truncated_file_is_refused_naming_it(saved):
    directory, _ = saved
    path = _network_file(directory, "reaching")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptStore, match=r"reaching-[0-9a-f]{16}\.npz: truncated"):
        Store(directory, FP).load()


def test_flipped_byte_is_refused_naming_it(saved):
    directory, _ = saved
    path = _network_file(directory, "centering")
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptStore, match=r"centering-[0-9a-f]{16}\.npz: checksum mismatch"):
        Store(directory, FP).load()


def test_missing_file_is_refused_naming_it(saved):
    directory, _ = saved
    path = _network_file(directory, "approaching")
    path.unlink()
    with pytest.raises(CorruptStore, match=r"approaching-[0-9a-f]{16}\.npz: missing"):
        Store(directory, FP).load()


def test_an_edited_manifest_is_refused(saved):
    directory, _ = saved
    text = (directory / MANIFEST).read_text()
    edited = text.replace('"generation": 1', '"generation": 7')
    assert edited != text
    (directory / MANIFEST).write_text(edited)
    with pytest.raises(CorruptStore, match="manifest checksum"):
        Store(directory, FP).load()
    (directory / MANIFEST).write_text("{not json")
    with pytest.raises(CorruptStore, match="not a valid manifest"):
        Store(directory, FP).load()


def test_a_checksummed_file_of_another_kind_is_refused(saved):
    directory, _ = saved
    _rewrite_network(directory, "centering", b"PK\x03\x04 this is not a network")
    with pytest.raises(CorruptStore, match="cannot be read as a NOVICE network"):
        Store(directory, FP).load()


def test_a_network_file_under_another_name_is_refused(saved):
    directory, _ = saved
    manifest = json.loads((directory / MANIFEST).read_text())
    body = manifest["body"]
    body["networks"]["centering"] = dict(body["networks"]["approaching"])
    manifest["sha256"] = store_module._manifest_digest(body)
    (directory / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(CorruptStore, match="unexpected file"):
        Store(directory, FP).load()


# --------------------------------------------------------------------------------------
# Fingerprints
# --------------------------------------------------------------------------------------


def test_fingerprint_is_stable_and_sensitive():
    reordered = {"cameras": {"height": 240.0, "width": 256, "right": "/dev/video2", "left": "/dev/video0"},
                 "arm": {"joint_limits_deg": ((-175.0, 175), (-90, 110), (-110, 110)), "port": "/dev/ttyS1"},
                 "robot": "novice"}
    assert fingerprint(reordered) == FP
    assert fingerprint({**CONFIG, "cameras": {**CONFIG["cameras"], "width": 320}}) != FP
    assert fingerprint({"a": np.array([1.0, 2.0]), "b": np.float64(3)}) == fingerprint({"a": [1, 2], "b": 3})
    assert fingerprint({"flag": True}) != fingerprint({"flag": 1})
    assert len(FP) == 64 and int(FP, 16) >= 0
    with pytest.raises(ValueError, match="not finite"):
        fingerprint({"x": float("nan")})
    with pytest.raises(TypeError, match="config.x"):
        fingerprint({"x": object()})


def test_wrong_fingerprint_refuses_unless_adopted(saved):
    directory, nets = saved
    other = fingerprint({**CONFIG, "cameras": {**CONFIG["cameras"], "width": 320}})
    with pytest.raises(FingerprintMismatch, match="retrain, or adapt from the stored state with adopt=True") as caught:
        Store(directory).load(other)
    assert isinstance(caught.value, StoreError)
    assert caught.value.stored == FP and caught.value.current == other
    adopted = Store(directory).load(other, adopt=True)
    assert adopted["reaching"].predict(_probe(nets["reaching"])) == pytest.approx(
        nets["reaching"].predict(_probe(nets["reaching"])), abs=0)


# --------------------------------------------------------------------------------------
# Crashes during a save
# --------------------------------------------------------------------------------------

_SAVE_LOOP = textwrap.dedent(
    """
    import sys
    import numpy as np
    from noviced.nets import approaching_net, centering_net, reaching_net
    from noviced.store import Store

    directory, fp, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rng = np.random.default_rng(seed)
    nets = [reaching_net(), centering_net(), approaching_net()]
    for _ in range(300):
        nets[0].add(rng.uniform(0, 255, 4), [rng.uniform(-25, 25), rng.uniform(20, 80), rng.uniform(-110, -40)])
        nets[1].add(rng.uniform(-120, 120, 2), [rng.uniform(-20, 20)])
        nets[2].add(rng.uniform(0, 239, 2), [float(rng.integers(0, 2))])
    store = Store(directory, fp)
    generation = 0
    while True:
        for net in nets:
            net.train(3, rng)  # every save of this loop gives all networks one more version
        store.save(nets)
        generation += 1
        if generation == 1:
            print("saved", flush=True)
    """
)


@pytest.mark.slow
def test_a_crash_mid_save_always_leaves_a_consistent_store(tmp_path):
    directory = tmp_path / "data"
    rng = np.random.default_rng(20)
    generations = []
    interrupted = 0
    for attempt in range(20):
        child = subprocess.Popen([sys.executable, "-c", _SAVE_LOOP, str(directory), FP, str(attempt)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            line = child.stdout.readline()
            assert line == b"saved\n", child.stderr.read().decode()
            # let it get into a later save, then kill it somewhere inside one
            time.sleep(float(rng.uniform(0.0, 0.05)))
            child.send_signal(signal.SIGKILL)
        finally:
            child.wait()
            child.stdout.close()
            child.stderr.close()
        assert child.returncode == -signal.SIGKILL
        store = Store(directory, FP)
        loaded = store.load()  # verifies every checksum; raises if anything is inconsistent
        versions = {net.version for net in loaded.values()}
        assert len(versions) == 1, f"attempt {attempt}: networks from different saves: {versions}"
        body = store.manifest()
        assert {e["version"] for e in body["networks"].values()} == versions
        generations.append(body["generation"])
        # files on disk: the manifest's, plus the leftovers of a save the kill interrupted
        referenced = {e["file"] for e in body["networks"].values()}
        on_disk = {p.name for p in directory.iterdir()} - {MANIFEST, ".lock"}
        assert referenced <= on_disk
        interrupted += bool(on_disk - referenced)
    assert generations == sorted(generations) and generations[-1] > 20
    # the kills really land inside saves (about 2 in 3 do; a save takes ~3 ms of a ~5 ms loop)
    assert interrupted >= 1


# --------------------------------------------------------------------------------------
# Fuzzing the loader: only StoreError-family errors may escape
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("pristine")
    nets = _trained_networks(seed=5)
    Store(directory, FP).save({"centering": nets["centering"], "approaching": nets["approaching"]})
    return directory


def _copy(pristine: Path) -> Path:
    target = Path(tempfile.mkdtemp(prefix="novice-fuzz-"))
    shutil.copytree(pristine, target, dirs_exist_ok=True)
    return target


def _load_only_store_errors(directory: Path) -> None:
    try:
        Store(directory, FP).load()
    except StoreError:
        pass
    finally:
        shutil.rmtree(directory)


FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(data=st.binary(max_size=3000), fix_checksum=st.booleans(), name=st.sampled_from(["centering", "approaching"]))
def test_fuzz_random_bytes_as_a_network_file(pristine, data, fix_checksum, name):
    directory = _copy(pristine)
    if fix_checksum:
        _rewrite_network(directory, name, data)
    else:
        _network_file(directory, name).write_bytes(data)
    with pytest.raises(StoreError):
        try:
            Store(directory, FP).load()
        finally:
            shutil.rmtree(directory)


@FUZZ
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=8),
       cut=st.one_of(st.none(), st.floats(0, 1)), name=st.sampled_from(["centering", "approaching"]))
def test_fuzz_damaged_network_file_with_valid_checksum(pristine, edits, cut, name):
    directory = _copy(pristine)
    data = bytearray(_network_file(directory, name).read_bytes())
    for where, value in edits:
        data[int(where * len(data))] = value
    if cut is not None:
        data = data[: int(cut * len(data))]
    _rewrite_network(directory, name, bytes(data))
    _load_only_store_errors(directory)


@FUZZ
@given(data=st.binary(max_size=2000))
def test_fuzz_random_bytes_as_the_manifest(pristine, data):
    directory = _copy(pristine)
    (directory / MANIFEST).write_bytes(data)
    with pytest.raises(StoreError):
        try:
            Store(directory, FP).load()
        finally:
            shutil.rmtree(directory)


@FUZZ
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.characters(min_codepoint=32, max_codepoint=126)),
                      min_size=1, max_size=6))
def test_fuzz_edited_manifest_with_valid_self_checksum(pristine, edits):
    directory = _copy(pristine)
    text = list((directory / MANIFEST).read_text())
    for where, char in edits:
        text[int(where * len(text))] = char
    try:
        manifest = json.loads("".join(text))
        manifest["sha256"] = store_module._manifest_digest(manifest["body"])
        (directory / MANIFEST).write_text(json.dumps(manifest))
    except Exception:  # noqa: BLE001 - whatever the rewrite fails on, the manifest is made corrupt
        (directory / MANIFEST).write_text("".join(text))  # no longer JSON: must fail as corrupt
    _load_only_store_errors(directory)
