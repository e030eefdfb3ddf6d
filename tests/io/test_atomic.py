"""Atomic writes: complete output or none, never a partial file or folder."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_output_dir, atomic_path, atomic_write_bytes, atomic_write_text


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_write_text_and_bytes_replace_and_leave_no_temporaries(tmp_path):
    p = tmp_path / "sub" / "a.txt"
    assert atomic_write_text(p, "first\n") == p
    atomic_write_text(p, "second é\n")
    assert p.read_text(encoding="utf-8") == "second é\n"
    data = bytes(range(256))
    atomic_write_bytes(tmp_path / "b.bin", data)
    assert (tmp_path / "b.bin").read_bytes() == data
    assert _leftovers(tmp_path) == [] and _leftovers(p.parent) == []


def test_atomic_path_keeps_suffix_and_replaces_on_success(tmp_path):
    target = tmp_path / "arr.npy"
    target.write_text("old")
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".npy" and tmp.parent == tmp_path and not tmp.exists()
        np.save(tmp, np.arange(5))
    assert np.array_equal(np.load(target), np.arange(5))
    assert _leftovers(tmp_path) == []


def test_atomic_path_failure_keeps_old_file_and_removes_temporary(tmp_path):
    target = tmp_path / "t.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash while writing")
    assert target.read_text() == "old"
    assert _leftovers(tmp_path) == []
    # A block that writes nothing is an error too, and leaves the old file.
    with pytest.raises(FileNotFoundError), atomic_path(target):
        pass
    assert target.read_text() == "old"


def test_output_dir_success_and_failure(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ValueError), atomic_output_dir(out) as tmp:
        (tmp / "part.txt").write_text("x")
        raise ValueError("boom")
    assert not out.exists() and list(tmp_path.iterdir()) == []
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("A")
        assert not out.exists()
    assert (out / "a.txt").read_text() == "A"
    assert _leftovers(tmp_path) == []


def test_output_dir_refuses_non_empty_unless_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    with pytest.raises(InputError, match="not empty") as err:
        with atomic_output_dir(out):
            pass
    assert str(out) in str(err.value)
    assert (out / "keep.txt").read_text() == "old"
    # overwrite: the old folder survives a failure, and is replaced as a whole on success.
    with pytest.raises(KeyError), atomic_output_dir(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
        raise KeyError("x")
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    with atomic_output_dir(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert _leftovers(tmp_path) == []


def test_output_dir_accepts_existing_empty_folder_and_rejects_a_file(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    with atomic_output_dir(out) as tmp:
        (tmp / "f").write_text("1")
    assert (out / "f").read_text() == "1"
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(InputError, match="existing file"), atomic_output_dir(f):
        pass
