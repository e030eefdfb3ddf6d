"""Detect's writes go through :mod:`fbtrack.io.atomic`: two writers of one table or chunk never
share a temporary (two ``fbtrack detect`` runs on one experiment crashed one of them when the
temporary was ``detections.csv.tmp``), and a failed write leaves the previous files and no
temporary behind."""

import errno
import json

import numpy as np
import pandas as pd
import pytest

from fbtrack.detect.chunks import _finished_chunks, _write_chunk
from fbtrack.detect.stage import _write_tables
from fbtrack.detect.tracker import TrackState
from fbtrack.io.atomic import OutputError, is_temporary


def _table(value: float) -> pd.DataFrame:
    return pd.DataFrame({"camera": ["front", "top"], "frame": [3, 4], "u": [value, 2 * value]})


def test_two_writers_of_one_table_do_not_collide(tmp_path, monkeypatch):
    """The second writer runs whole while the first is writing its temporary CSV: with a fixed
    temporary name it would take the first's file away and the first's rename would fail."""
    csv, pq = tmp_path / "detections.csv", tmp_path / "detections.parquet"
    to_csv = pd.DataFrame.to_csv
    temps = []

    def nested(self, path, *args, **kwargs):
        temps.append(path)
        out = to_csv(self, path, *args, **kwargs)
        if len(temps) == 1:
            _write_tables(_table(2.0), csv, pq)      # the other run, in between
        return out

    monkeypatch.setattr(pd.DataFrame, "to_csv", nested)
    _write_tables(_table(1.0), csv, pq)
    assert len(temps) == 2 and temps[0] != temps[1]
    assert all(is_temporary(t) and t.suffix == ".csv" for t in temps)
    # The first run finished last: its table stands, both files agree, nothing else is left.
    pd.testing.assert_frame_equal(pd.read_csv(csv), _table(1.0))
    pd.testing.assert_frame_equal(pd.read_parquet(pq), _table(1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["detections.csv", "detections.parquet"]


def test_a_failed_table_write_leaves_the_old_tables_and_no_temporary(tmp_path, monkeypatch):
    csv, pq = tmp_path / "detections.csv", tmp_path / "detections.parquet"
    _write_tables(_table(1.0), csv, pq)
    before = csv.read_bytes(), pq.read_bytes()

    def full_disk(self, path, *args, **kwargs):
        with open(path, "wb") as fh:                # a partial file, then the disk is full
            fh.write(b"PAR1")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full_disk)
    with pytest.raises(OutputError, match="no space left"):
        _write_tables(_table(5.0), csv, pq)
    assert (csv.read_bytes(), pq.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["detections.csv", "detections.parquet"]


def test_chunks_are_written_atomically_and_a_failed_one_is_not_finished(tmp_path, monkeypatch):
    rows = [{"camera": "front", "frame": k, "u_raw": float(k)} for k in range(4)]
    state = TrackState(mode="track", uv=[1.0, 2.0], last_frame=3)
    arrays = {"background": np.arange(6, dtype=np.float32).reshape(2, 3)}
    _write_chunk(tmp_path, 0, rows, state, "fp", arrays)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "chunk_0000000.bg.npz", "chunk_0000000.json", "chunk_0000000.parquet"]
    meta = json.loads((tmp_path / "chunk_0000000.json").read_text())
    assert meta["n_rows"] == 4 and meta["state"]["uv"] == [1.0, 2.0]
    with np.load(tmp_path / "chunk_0000000.bg.npz") as data:
        np.testing.assert_array_equal(data["background"], arrays["background"])

    def fail(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", fail)
    with pytest.raises(OSError):
        _write_chunk(tmp_path, 4, rows, state, "fp", arrays)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert not any(is_temporary(n) for n in names)
    # The second chunk has no state file: it is not finished, the first one is.
    assert "chunk_0000004.json" not in names
    parts, resume_at, saved, _ = _finished_chunks(tmp_path, 0, 100, 4, "fp")
    assert len(parts) == 1 and resume_at == 4 and saved == state
