"""Fingerprints, manifests, the experiment lock and the atomic writers they rest on."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import stat
import threading
import time

import pytest

from fbtrack.io import manifest as mf
from fbtrack.io.atomic import (
    OutputError,
    atomic_output_dir,
    atomic_path,
    atomic_write_bytes,
    ensure_folder,
    is_temporary,
)
from fbtrack.io.manifest import (
    ExperimentLock,
    LockError,
    Manifest,
    digest,
    file_sha256,
    locked,
    output_problems,
    read_manifest,
    write_manifest,
)
from fbtrack.results_layout import STAGE_NAMES, ResultsLayout


# -- content hashes -------------------------------------------------------------------------
def test_file_hash_is_the_content_sha256_and_sees_an_edit_that_keeps_the_time(tmp_path):
    p = tmp_path / "fan.csv"
    p.write_bytes(b"time,fan\n0,30\n")
    assert file_sha256(p) == hashlib.sha256(b"time,fan\n0,30\n").hexdigest()
    st = p.stat()
    p.write_bytes(b"time,fan\n0,31\n")              # same size ...
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))  # ... and time stamp
    assert file_sha256(p) == hashlib.sha256(b"time,fan\n0,31\n").hexdigest()
    # Touching a file does not change its hash.
    os.utime(p, (time.time() + 50, time.time() + 50))
    assert file_sha256(p) == hashlib.sha256(b"time,fan\n0,31\n").hexdigest()


def test_an_old_file_is_hashed_once_per_process(tmp_path, monkeypatch):
    p = tmp_path / "video.mp4"
    p.write_bytes(os.urandom(3 << 20))
    os.utime(p, (time.time() - 60, time.time() - 60))
    first = file_sha256(p)
    reads = []
    real = open
    monkeypatch.setattr("builtins.open", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    assert file_sha256(p) == first and reads == []


def test_digest_is_canonical():
    assert digest({"b": 1, "a": [1, 2]}) == digest({"a": [1, 2], "b": 1})
    assert digest({"a": 1}) != digest({"a": 1.5})


# -- manifests -------------------------------------------------------------------------------
def _manifest(tmp_path) -> Manifest:
    out = tmp_path / "results"
    out.mkdir()
    (out / "sync.json").write_text("{}")
    return Manifest("sync", "f" * 64, "0.1.0", {"sync": {}}, {},
                    mf.outputs_record({"sync.json": out / "sync.json"}))


def test_manifest_round_trip_and_output_checks(tmp_path):
    m = _manifest(tmp_path)
    path = tmp_path / "results" / "manifests" / "sync.json"
    write_manifest(path, m)
    back = read_manifest(path)
    assert back == m
    assert output_problems(back, tmp_path / "results") == []
    (tmp_path / "results" / "sync.json").write_text("{ }")
    assert output_problems(back, tmp_path / "results") == [
        "sync.json changed since the stage wrote it"]
    (tmp_path / "results" / "sync.json").unlink()
    assert output_problems(back, tmp_path / "results") == ["sync.json is missing"]


@pytest.mark.parametrize("text", ["", "{", "[]", '{"format": 99}', '{"format": 1, "x": 2}'])
def test_an_unreadable_manifest_counts_as_none(tmp_path, text):
    p = tmp_path / "m.json"
    p.write_text(text)
    assert read_manifest(p) is None
    assert read_manifest(tmp_path / "absent.json") is None


def test_layout_names_every_stage_file(tmp_path):
    lay = ResultsLayout(tmp_path)
    every = [p for s in STAGE_NAMES for f in [lay.stage_files(s, ("front", "left"))]
             for p in (*f.required, *f.optional, *f.folders, *f.scratch)]
    names = {lay.relative(p) for p in every}
    assert {"calibration.json", "calibration_left.png", "sync.json", "detections.parquet",
            "trajectory.csv", "posterior.nc", "chain.npz", "report.html", "figures",
            ".detect_chunks"} <= names
    assert len(names) == len(every)                  # no file is two stages'
    assert lay.manifest("fit") == tmp_path / "manifests" / "fit.json"
    with pytest.raises(KeyError, match="unknown stage 'plot'"):
        lay.stage_files("plot")


# -- the lock ---------------------------------------------------------------------------------
def test_lock_is_exclusive_reentrant_and_removed(tmp_path):
    path = tmp_path / "results" / ".lock"
    with ExperimentLock(path):
        holder = json.loads(path.read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        with ExperimentLock(path):                   # the same thread again
            pass
        assert path.is_file()
        errors = []

        def other():
            try:
                ExperimentLock(path).acquire()
            except LockError as exc:
                errors.append(str(exc))

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert len(errors) == 1 and "another thread of this process holds" in errors[0]
    assert not path.exists()


def test_a_lock_of_a_dead_process_or_silent_too_long_is_stale(tmp_path, monkeypatch):
    path = tmp_path / ".lock"
    path.write_text(json.dumps({"pid": 2 ** 22 + 12345, "host": socket.gethostname(),
                                "started": "x", "token": "t"}))
    with ExperimentLock(path):                   # no such pid: broken
        assert json.loads(path.read_text())["pid"] == os.getpid()
    # On another host: held while it beats, stale once silent for STALE_AFTER_S.
    path.write_text(json.dumps({"pid": 1, "host": "elsewhere", "started": "x"}))
    with pytest.raises(LockError, match="another fbtrack run \\(pid 1 on host elsewhere\\)"):
        ExperimentLock(path).acquire()
    old = time.time() - mf.STALE_AFTER_S - 5
    os.utime(path, (old, old))
    with ExperimentLock(path):
        pass
    assert not path.exists()


def test_a_held_lock_beats(tmp_path, monkeypatch):
    monkeypatch.setattr(mf, "HEARTBEAT_S", 0.05)
    path = tmp_path / ".lock"
    with ExperimentLock(path):
        old = time.time() - 100
        os.utime(path, (old, old))
        time.sleep(0.3)
        assert time.time() - path.stat().st_mtime < 5


def test_locks_of_several_experiments_are_taken_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a" / ".lock", tmp_path / "b" / ".lock"
    b.parent.mkdir()
    b.write_text(json.dumps({"pid": 1, "host": "elsewhere", "started": "x"}))
    with pytest.raises(LockError):
        with locked([b, a, a]):
            pass
    assert not a.exists()                        # a was taken first (sorted) and given back
    b.unlink()
    with locked([b, a, a]):
        assert a.is_file() and b.is_file()
    assert not a.exists() and not b.exists()


# -- atomic writes ------------------------------------------------------------------------------
def test_outputs_get_the_umask_s_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        f = atomic_write_bytes(tmp_path / "a.json", b"{}")
        with atomic_path(tmp_path / "b.csv") as tmp:
            tmp.write_text("x")
        with atomic_output_dir(tmp_path / "twin") as d:
            (d / "c.txt").write_text("c")
    finally:
        os.umask(old)
    mode = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (f, tmp_path / "b.csv",
                                                             tmp_path / "twin")}
    assert mode == {"a.json": 0o644, "b.csv": 0o644, "twin": 0o755}


def test_concurrent_writers_of_one_file_never_collide(tmp_path):
    target = tmp_path / "detections.csv"
    errors = []

    def write(i):
        try:
            for _ in range(40):
                atomic_write_bytes(target, f"writer {i}\n".encode() * 1000)
        except Exception as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    lines = set(target.read_text().splitlines())
    assert len(lines) == 1 and lines.pop().startswith("writer ")
    assert [p for p in tmp_path.iterdir() if is_temporary(p)] == []


def test_a_file_in_the_way_and_a_full_disk_are_clear_errors(tmp_path, monkeypatch):
    (tmp_path / "results").write_text("x")
    with pytest.raises(OutputError, match="results: is a file, not a folder"):
        atomic_write_bytes(tmp_path / "results" / "a.json", b"{}")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        ensure_folder(tmp_path / "results" / "manifests")

    def full(fd):   # a full disk shows at the latest when the data are flushed
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputError, match="no space left on the device") as exc:
        atomic_write_bytes(tmp_path / "out" / "big.bin", b"x" * 10)
    assert exc.value.errno == 28 and isinstance(exc.value, OSError)
    assert list((tmp_path / "out").iterdir()) == []
