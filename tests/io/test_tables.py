"""Tables: CSV + Parquet round trips give the same numbers; bad files give InputError."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.errors import InputError
from fbtrack.io.tables import read_table, write_table


def _detections(seed: int, n: int = 50) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    u = rng.uniform(0, 2688, n)
    u[rng.random(n) < 0.2] = np.nan
    return pd.DataFrame({
        "camera": rng.choice(["front", "left", "top"], n), "frame": np.arange(n),
        "time": np.arange(n) / 30.0, "u": u, "v": rng.uniform(0, 1520, n) * 1e-3 / 7,
        "occluded": rng.random(n) < 0.3, "phase": rng.choice(["flaming", "glowing"], n),
    })


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_csv_and_parquet_round_trip_exactly(tmp_path, seed):
    df = _detections(seed)
    path = write_table(df, tmp_path / "out" / "detections.csv")
    assert path.is_file() and path.with_suffix(".parquet").is_file()
    for p in (path, path.with_suffix(".parquet")):
        back = read_table(p)
        assert list(back.columns) == list(df.columns)
        for col in df.columns:
            a, b = df[col].to_numpy(), back[col].to_numpy()
            if a.dtype.kind == "f":
                # Bit-identical floats, NaN where NaN.
                assert np.array_equal(a, b.astype(float), equal_nan=True)
            else:
                assert list(a) == list(b), col
    assert read_table(path.with_suffix(".parquet"))["occluded"].dtype == bool


def test_named_index_becomes_a_column_and_parquet_keeps_attrs(tmp_path):
    df = pd.DataFrame({"x": [1.5, 2.5]}, index=pd.Index([10, 11], name="frame"))
    df.attrs["units"] = {"x": "m"}
    p = write_table(df, tmp_path / "t.csv")
    assert list(read_table(p).columns) == ["frame", "x"]
    assert read_table(p.with_suffix(".parquet")).attrs["units"] == {"x": "m"}
    write_table(df, tmp_path / "only.csv", parquet=False)
    assert not (tmp_path / "only.parquet").exists()


def test_read_table_errors_name_file_and_problem(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_table(tmp_path / "missing.csv")
    bad = tmp_path / "x.txt"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="unknown table format"):
        read_table(bad)
    empty = tmp_path / "e.csv"
    empty.write_text("")
    with pytest.raises(InputError, match="empty") as err:
        read_table(empty)
    assert str(empty) in str(err.value)
    ok = tmp_path / "ok.csv"
    ok.write_text("camera,frame\nfront,1\n")
    with pytest.raises(InputError, match="missing column.*u_raw"):
        read_table(ok, columns=["camera", "frame", "u_raw"])
    broken = tmp_path / "b.parquet"
    broken.write_bytes(b"not parquet at all")
    with pytest.raises(InputError, match="cannot parse"):
        read_table(broken)
    with pytest.raises(ValueError):
        write_table(pd.DataFrame({"a": [1]}), tmp_path / "t.parquet")
