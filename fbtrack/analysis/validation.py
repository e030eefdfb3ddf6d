"""2D detection accuracy against a reference: the twin's truth or manual (CVAT) boxes.

The paper validated its tracker on manually annotated frames; fbtrack does the same per camera,
and on the synthetic twin against exact truth. Definitions (per camera, over the frames present
in the reference; pixels are distorted image pixels, fbtrack convention):

- a **detection** is a row with a finite centre ``(u_raw, v_raw)``;
- the **reference** says, per frame, whether the sample is ``visible`` and where (``u, v``);
- a detection is **correct** when the reference is visible and the centre error is at most one
  sample size (``sample_size_px``), **false** when it is farther, or the reference says the
  sample is not visible;
- a visible reference frame without a correct detection is **missed**.

``error_median_px`` and ``error_p95_px`` are over correct detections (the localisation accuracy
once the right object was found); ``error_p95_all_px`` includes the false ones on visible frames.
``false_rate`` = false / detections, ``false_per_visible`` = false / visible reference frames,
``miss_rate`` = missed / visible reference frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.annotations import BoxTrack
from fbtrack.io.tables import read_table

__all__ = ["compare_detections", "match_detections", "reference_from_tracks",
           "reference_from_truth", "sample_size_from_reference"]

_CAMERAS = ("front", "left", "top")
_TRUTH_COLUMNS = ("frame", "visible", "u", "v")


def _sizes(sample_size_px: float | dict[str, float], cameras: Iterable[str]) -> dict[str, float]:
    if isinstance(sample_size_px, dict):
        missing = [c for c in cameras if c not in sample_size_px]
        if missing:
            raise ValueError(f"sample_size_px has no entry for camera(s) {missing}")
        sizes = {c: float(sample_size_px[c]) for c in cameras}
    else:
        sizes = {c: float(sample_size_px) for c in cameras}
    for c, s in sizes.items():
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"sample_size_px for {c!r} must be > 0, got {s}")
    return sizes


def _check_columns(df: pd.DataFrame, needed: tuple[str, ...], what: str) -> None:
    missing = [c for c in needed if c not in df.columns]
    if missing:
        raise ValueError(f"{what} lacks column(s) {missing}")


def match_detections(detections: pd.DataFrame, reference: pd.DataFrame,
                     sample_size_px: float | dict[str, float]) -> pd.DataFrame:
    """Per reference frame: the detection, the error and the verdict.

    Parameters
    ----------
    detections:
        Columns ``camera, frame, u_raw, v_raw`` (centre, distorted px; NaN = nothing found).
        At most one row per camera and frame.
    reference:
        Columns ``camera, frame, visible, u, v`` (distorted px). At most one row per camera
        and frame.
    sample_size_px:
        The sample's size in px (one number, or one per camera): the distance beyond which a
        detection is counted as a false one.

    Returns
    -------
    pandas.DataFrame
        One row per reference row: ``camera, frame, visible, u, v, u_raw, v_raw, detected,
        error_px`` (NaN unless both exist), ``correct, false, missed`` (bool).
    """
    _check_columns(detections, ("camera", "frame", "u_raw", "v_raw"), "detections")
    _check_columns(reference, ("camera", "frame", "visible", "u", "v"), "reference")
    for df, what in ((detections, "detections"), (reference, "reference")):
        dup = df.duplicated(["camera", "frame"])
        if dup.any():
            row = df.loc[dup, ["camera", "frame"]].iloc[0]
            raise ValueError(f"{what} has several rows for camera {row['camera']!r} frame "
                             f"{int(row['frame'])}")
    ref = reference[["camera", "frame", "visible", "u", "v"]].copy()
    ref["camera"] = ref["camera"].astype(str)
    ref["frame"] = ref["frame"].astype(np.int64)
    det = detections[["camera", "frame", "u_raw", "v_raw"]].copy()
    det["camera"] = det["camera"].astype(str)
    det["frame"] = det["frame"].astype(np.int64)
    out = ref.merge(det, on=["camera", "frame"], how="left", validate="one_to_one")
    sizes = _sizes(sample_size_px, sorted(out["camera"].unique()))
    limit = out["camera"].map(sizes).to_numpy(float)
    visible = (out["visible"].astype(bool) & np.isfinite(out["u"]) & np.isfinite(out["v"]))
    visible = visible.to_numpy(bool)
    detected = (np.isfinite(out["u_raw"].to_numpy(float))
                & np.isfinite(out["v_raw"].to_numpy(float)))
    err = np.hypot(out["u_raw"].to_numpy(float) - out["u"].to_numpy(float),
                   out["v_raw"].to_numpy(float) - out["v"].to_numpy(float))
    err = np.where(visible & detected, err, np.nan)
    correct = visible & detected & (err <= limit)
    out["visible"] = visible
    out["detected"] = detected
    out["error_px"] = err
    out["correct"] = correct
    out["false"] = detected & ~correct
    out["missed"] = visible & ~correct
    return out


def compare_detections(detections: pd.DataFrame, reference: pd.DataFrame,
                       sample_size_px: float | dict[str, float]) -> pd.DataFrame:
    """Detection accuracy per camera (and ``all``) against a reference.

    Parameters are those of :func:`match_detections`; the definitions are in the module
    docstring.

    Returns
    -------
    pandas.DataFrame
        Indexed by ``camera`` (the cameras in the reference, then ``all``) with columns
        ``n_frames`` (reference rows), ``n_reference`` (visible reference frames),
        ``n_detected`` (detections on reference frames), ``n_correct``, ``n_false``,
        ``n_missed``, ``error_median_px``, ``error_p95_px``, ``error_mean_px``,
        ``error_p95_all_px``, ``miss_rate``, ``false_rate``, ``false_per_visible``.
    """
    m = match_detections(detections, reference, sample_size_px)
    rows = {}
    cams = sorted(m["camera"].unique(),
                  key=lambda c: (_CAMERAS.index(c) if c in _CAMERAS else len(_CAMERAS), c))
    for cam, g in [*((c, m[m["camera"] == c]) for c in cams), ("all", m)]:
        rows[cam] = _summary(g)
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "camera"
    return table


def _summary(g: pd.DataFrame) -> dict[str, float]:
    n_vis = int(g["visible"].sum())
    n_det = int(g["detected"].sum())
    ok = g.loc[g["correct"], "error_px"].to_numpy(float)
    all_vis = g.loc[g["visible"] & g["detected"], "error_px"].to_numpy(float)
    n_false = int(g["false"].sum())
    n_missed = int(g["missed"].sum())

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "n_frames": len(g), "n_reference": n_vis, "n_detected": n_det,
        "n_correct": int(ok.size), "n_false": n_false, "n_missed": n_missed,
        "error_median_px": pct(ok, 50), "error_p95_px": pct(ok, 95),
        "error_mean_px": float(ok.mean()) if ok.size else float("nan"),
        "error_p95_all_px": pct(all_vis, 95),
        "miss_rate": n_missed / n_vis if n_vis else float("nan"),
        "false_rate": n_false / n_det if n_det else float("nan"),
        "false_per_visible": n_false / n_vis if n_vis else float("nan"),
    }


def reference_from_tracks(tracks: list[BoxTrack]) -> pd.DataFrame:
    """A reference table from annotation tracks (e.g. :func:`fbtrack.io.annotations.
    read_cvat_video_xml`): the box centre where in view, ``visible=False`` where ``outside``.

    Pass only the primary sample's tracks (one per camera, or several that do not overlap in
    time); the entries are used as given (call :meth:`BoxTrack.interpolated` first to fill
    keyframe-only tracks).

    Returns
    -------
    pandas.DataFrame
        ``camera, frame, visible, u, v, xmin, ymin, xmax, ymax, keyframe, occluded`` sorted by
        camera and frame (distorted px, fbtrack convention).

    Raises
    ------
    ValueError
        A track without a camera name, or two tracks in view on the same camera and frame.
    """
    parts = []
    for t in tracks:
        if not t.camera:
            raise ValueError(f"track {t.track_id} ({t.label!r}) has no camera name")
        c = t.centres
        box = np.where(t.outside[:, None], np.nan, t.boxes)
        parts.append(pd.DataFrame({
            "camera": t.camera, "frame": t.frames, "visible": ~t.outside,
            "u": c[:, 0], "v": c[:, 1], "xmin": box[:, 0], "ymin": box[:, 1],
            "xmax": box[:, 2], "ymax": box[:, 3], "keyframe": t.keyframe, "occluded": t.occluded,
        }))
    if not parts:
        return pd.DataFrame(columns=["camera", "frame", "visible", "u", "v", "xmin", "ymin",
                                     "xmax", "ymax", "keyframe", "occluded"])
    ref = pd.concat(parts, ignore_index=True)
    # Where tracks overlap, an in-view entry wins over an outside one; two in-view is ambiguous.
    ref = ref.sort_values(["camera", "frame", "visible"], ascending=[True, True, False],
                          kind="stable")
    both = ref[ref["visible"]].duplicated(["camera", "frame"])
    if both.any():
        row = ref[ref["visible"]][both].iloc[0]
        raise ValueError(f"two tracks are in view on camera {row['camera']!r} frame "
                         f"{int(row['frame'])}; pass only the primary sample's track")
    ref = ref.drop_duplicates(["camera", "frame"], keep="first")
    return ref.reset_index(drop=True)


def reference_from_truth(truth_dir: str | Path) -> pd.DataFrame:
    """The twin's truth as a reference table, from ``truth_dir/<camera>.csv``.

    Each file has (at least) ``frame, visible, u, v`` and usually ``time, xmin, ymin, xmax,
    ymax`` (distorted px, frame = index in that camera's video).

    Returns
    -------
    pandas.DataFrame
        ``camera`` plus the files' columns, for the cameras found (front, left, top).

    Raises
    ------
    InputError
        The folder or every camera file is missing, or a file lacks a required column.
    """
    truth_dir = Path(truth_dir)
    if not truth_dir.is_dir():
        raise InputError("truth folder not found", truth_dir)
    parts = []
    for cam in _CAMERAS:
        path = truth_dir / f"{cam}.csv"
        if not path.is_file():
            continue
        df = read_table(path, columns=_TRUTH_COLUMNS)
        df.insert(0, "camera", cam)
        df["visible"] = df["visible"].astype(bool)
        parts.append(df)
    if not parts:
        raise InputError(f"no camera truth files ({', '.join(c + '.csv' for c in _CAMERAS)})",
                         truth_dir)
    return pd.concat(parts, ignore_index=True)


def sample_size_from_reference(reference: pd.DataFrame) -> dict[str, float]:
    """The sample's size (px) per camera: the median over visible frames of the larger side of
    the reference box (``xmin..ymax``). Used as the false-detection distance."""
    _check_columns(reference, ("camera", "visible", "xmin", "ymin", "xmax", "ymax"), "reference")
    vis = reference[reference["visible"].astype(bool)]
    side = np.maximum(vis["xmax"] - vis["xmin"], vis["ymax"] - vis["ymin"])
    sizes = side.groupby(vis["camera"]).median()
    return {str(c): float(s) for c, s in sizes.items() if np.isfinite(s) and s > 0}
