"""Manual box annotations: CVAT for video 1.1 XML and MOT 1.1 CSV (docs/formats.md).

The paper validated its tracker against boxes drawn in CVAT by two opposite corners, one task
per camera. fbtrack reads and writes the two CVAT exports that keep track identity and timing:

- **CVAT for video 1.1** (``annotations.xml``): ``<track>`` elements holding ``<box frame=..
  outside=.. occluded=.. keyframe=.. xtl=.. ytl=.. xbr=.. ybr=..>``. Frame numbers are source-video
  frames (``start_frame + k * step``). Only keyframes carry information: as CVAT itself does, the
  reader drops the exported in-between boxes and re-creates them by linear interpolation between
  consecutive keyframes (unless the earlier one is ``outside``), and holds the last keyframe until
  the task's ``stop_frame`` unless it is ``outside``.
- **MOT 1.1** (``gt/gt.txt``): ``frame, track_id, x, y, w, h, not_ignored, class_id, visibility``
  with **1-based** frames (MOT frame 1 = video frame 0). Every listed row is a visible box; a gap
  in a track's frames means the object is absent there.

Pixel convention. CVAT's canvas (and MOT/COCO) put the *outer corner* of the top-left pixel at
(0, 0), so pixel centres sit at (i + 0.5, j + 0.5); fbtrack puts the *centre* of the top-left
pixel at (0, 0) (OpenCV). :class:`BoxTrack` holds fbtrack pixels; the readers subtract and the
writers add ``pixel_offset`` (default :data:`CVAT_PIXEL_OFFSET` = 0.5). MATLAB's 1-based pixels
need ``pixel_offset=1.0``. Coordinates are distorted pixels (as recorded).
"""

from __future__ import annotations

import csv
import io
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text

__all__ = ["CVAT_PIXEL_OFFSET", "BoxTrack", "read_cvat_video_xml", "read_mot_csv",
           "write_cvat_video_xml", "write_mot_csv"]

#: file coordinate = fbtrack coordinate + this, for CVAT, MOT and COCO boxes.
CVAT_PIXEL_OFFSET = 0.5
_CAMERAS = ("front", "left", "top")


@dataclass
class BoxTrack:
    """One annotated object in one camera's video.

    Attributes
    ----------
    camera:
        ``front``, ``left`` or ``top`` (empty if unknown).
    frames:
        (K,) int video frame indices, strictly increasing.
    boxes:
        (K, 4) float ``xtl, ytl, xbr, ybr`` in fbtrack distorted pixels (centre of the top-left
        pixel at (0, 0)); meaningless where ``outside``.
    outside:
        (K,) bool: the object is absent from the view from this frame on (until the next entry).
    label:
        The annotation label (``firebrand``).
    occluded:
        (K,) bool: partly hidden, box drawn where the annotator judged it to be.
    keyframe:
        (K,) bool: placed by a person (True) or interpolated (False).
    track_id:
        The track's id in its file.
    """

    camera: str
    frames: np.ndarray
    boxes: np.ndarray
    outside: np.ndarray
    label: str = "firebrand"
    occluded: np.ndarray | None = None
    keyframe: np.ndarray | None = None
    track_id: int = 0
    attributes: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        k = self.frames.size
        self.boxes = np.asarray(self.boxes, dtype=float).reshape(k, 4)
        self.outside = np.asarray(self.outside, dtype=bool).reshape(k)
        self.occluded = (np.zeros(k, bool) if self.occluded is None
                         else np.asarray(self.occluded, dtype=bool).reshape(k))
        self.keyframe = (np.ones(k, bool) if self.keyframe is None
                         else np.asarray(self.keyframe, dtype=bool).reshape(k))
        if k > 1 and np.any(np.diff(self.frames) <= 0):
            raise ValueError(f"track {self.track_id}: frames must be strictly increasing")

    def __len__(self) -> int:
        return int(self.frames.size)

    @property
    def centres(self) -> np.ndarray:
        """(K, 2) box centres (u, v) in fbtrack distorted pixels; NaN where ``outside``."""
        c = 0.5 * (self.boxes[:, :2] + self.boxes[:, 2:])
        c[self.outside] = np.nan
        return c

    def interpolated(self, stop: int | None = None, start: int = 0, step: int = 1) -> BoxTrack:
        """The track on every frame of its span, by CVAT's track rules applied to its keyframes.

        Between consecutive keyframes the box is interpolated linearly on the frame grid
        ``start + k * step`` unless the earlier one is ``outside`` (then the object is absent
        there, and no entries are made); leading ``outside`` keyframes are dropped; the last
        keyframe, if not ``outside``, is held through frame ``stop`` (if given). In-betweens get
        ``keyframe=False`` and the earlier keyframe's ``occluded``.
        """
        key = self.keyframe if self.keyframe.any() else np.ones(len(self), bool)
        frames, boxes = self.frames[key], self.boxes[key]
        outside, occluded = self.outside[key], self.occluded[key]
        if np.any((frames - start) % step):
            raise ValueError(f"track {self.track_id}: a keyframe is off the frame grid "
                             f"(start {start}, step {step})")
        first = int(np.argmax(~outside)) if (~outside).any() else outside.size
        parts = _interpolate_keyframes(frames[first:], boxes[first:], outside[first:],
                                       occluded[first:], start, step, stop)
        return replace(self, frames=parts[0], boxes=parts[1], outside=parts[2],
                       occluded=parts[3], keyframe=parts[4])

    def visible(self) -> BoxTrack:
        """The entries where the object is in view."""
        keep = ~self.outside
        return replace(self, frames=self.frames[keep], boxes=self.boxes[keep],
                       outside=self.outside[keep], occluded=self.occluded[keep],
                       keyframe=self.keyframe[keep])


# ----------------------------------------------------------------------------- CVAT for video


def _guess_camera(*texts: str | None) -> str:
    for text in texts:
        if not text:
            continue
        words = set(re.split(r"[^a-z]+", text.lower()))
        hits = [c for c in _CAMERAS if c in words]
        if len(hits) == 1:
            return hits[0]
    return ""


def _interpolate_keyframes(frames: np.ndarray, boxes: np.ndarray, outside: np.ndarray,
                           occluded: np.ndarray, start: int, step: int,
                           stop: int | None) -> tuple[np.ndarray, ...]:
    """CVAT's track semantics on keyframes (sorted): linear in-betweens on the task's frame
    grid after each non-outside keyframe, and a hold of the last one until ``stop``."""
    out_f, out_b, out_o, out_occ, out_k = [], [], [], [], []
    n = frames.size
    for i in range(n):
        out_f.append(frames[i])
        out_b.append(boxes[i])
        out_o.append(outside[i])
        out_occ.append(occluded[i])
        out_k.append(True)
        if outside[i]:
            continue
        if i + 1 < n:
            f1, b1 = frames[i + 1], boxes[i + 1]
        elif stop is not None and stop > frames[i]:
            f1, b1 = stop + step, boxes[i]  # hold through stop (inclusive)
        else:
            continue
        r0, r1 = (frames[i] - start) // step, (f1 - start) // step
        for r in range(r0 + 1, r1):
            a = (r - r0) / (r1 - r0)
            out_f.append(start + r * step)
            out_b.append(boxes[i] + a * (b1 - boxes[i]))
            out_o.append(False)
            out_occ.append(occluded[i])  # CVAT copies the earlier keyframe's flags
            out_k.append(False)
    return (np.array(out_f, np.int64), np.array(out_b, float).reshape(-1, 4),
            np.array(out_o, bool), np.array(out_occ, bool), np.array(out_k, bool))


def _int_attr(el: ET.Element, name: str, path: Path, default: int | None = None) -> int:
    value = el.get(name)
    if value is None:
        if default is None:
            raise InputError(f"<{el.tag}> lacks the '{name}' attribute", path)
        return default
    try:
        return int(value)
    except ValueError:
        raise InputError(f"<{el.tag}> attribute {name}={value!r} is not an integer",
                         path) from None


def _box_coords(el: ET.Element, path: Path, where: str) -> list[float]:
    try:
        return [float(el.attrib[k]) for k in ("xtl", "ytl", "xbr", "ybr")]
    except KeyError as exc:
        raise InputError(f"{where}: <box> lacks {exc.args[0]!r}", path) from None
    except ValueError as exc:
        raise InputError(f"{where}: <box> coordinate is not a number ({exc})", path) from None


def _meta_int(task: ET.Element | None, tag: str) -> int | None:
    if task is None:
        return None
    el = task.find(tag)
    if el is None or el.text is None or not el.text.strip():
        return None
    try:
        return int(el.text.strip())
    except ValueError:
        return None


def read_cvat_video_xml(path: str | Path, camera: str | None = None,
                        pixel_offset: float = CVAT_PIXEL_OFFSET,
                        labels: tuple[str, ...] | None = None) -> list[BoxTrack]:
    """Read the box tracks of a CVAT for video 1.1 export (``annotations.xml``).

    Parameters
    ----------
    path:
        The XML file.
    camera:
        Camera name to give the tracks; by default guessed from the task name or source video
        (a word ``front``, ``left`` or ``top``), else empty.
    pixel_offset:
        Subtracted from every coordinate (see the module docstring).
    labels:
        Keep only tracks with these labels (default: all).

    Returns
    -------
    list[BoxTrack]
        One per ``<track>`` with boxes, frames dense on the task's frame grid from the first
        keyframe (in-betweens have ``keyframe=False``). A "CVAT for images" file (``<image>``
        elements) gives one track per label with the images' boxes as keyframes.

    Raises
    ------
    InputError
        Not XML or not a CVAT annotations file, a box without coordinates or frame, two boxes of
        one track on the same frame, or a frame off the task's ``start + k * step`` grid.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("annotation file not found", path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(f"not well-formed XML: {exc}", path) from None
    if root.tag != "annotations":
        raise InputError(f"not a CVAT annotations file (root element <{root.tag}>)", path)
    version = (root.findtext("version") or "").strip()
    if version and version != "1.1":
        raise InputError(f"CVAT XML version {version!r}; fbtrack reads version 1.1", path)
    task = root.find("meta/task")
    if task is None:
        task = root.find("meta/job")
    start = _meta_int(task, "start_frame") or 0
    stop = _meta_int(task, "stop_frame")
    size = _meta_int(task, "size")
    step = 1
    ff = task.findtext("frame_filter") if task is not None else None
    if ff:
        m = re.search(r"step\s*=\s*(\d+)", ff)
        if m:
            step = max(1, int(m.group(1)))
    if stop is None and size is not None:
        stop = start + (size - 1) * step
    if camera is None:
        camera = _guess_camera(task.findtext("name") if task is not None else None,
                               root.findtext("meta/source"),
                               task.findtext("source") if task is not None else None, path.stem)

    tracks: list[BoxTrack] = []
    for tr in root.iter("track"):
        label = tr.get("label", "")
        if labels is not None and label not in labels:
            continue
        tid = _int_attr(tr, "id", path, default=len(tracks))
        where = f"track {tid}"
        rows: dict[int, tuple[list[float], bool, bool, bool]] = {}
        has_key_attr = False
        for box in tr.iter("box"):
            f = _int_attr(box, "frame", path)
            if f in rows:
                raise InputError(f"{where}: two boxes on frame {f}", path)
            if (f - start) % step:
                raise InputError(f"{where}: frame {f} is not on the task's frame grid "
                                 f"(start {start}, step {step})", path)
            key_attr = box.get("keyframe")
            has_key_attr |= key_attr is not None
            rows[f] = (_box_coords(box, path, f"{where}, frame {f}"), box.get("outside") == "1",
                       box.get("occluded") == "1", key_attr != "0")
        if not rows:
            continue
        frames = np.array(sorted(rows), np.int64)
        keep = np.array([rows[f][3] for f in frames])
        if not keep.any():
            # No keyframe flags set at all: take every box as placed by hand.
            keep[:] = True
        frames = frames[keep]
        keys = BoxTrack(camera, frames,
                        np.array([rows[f][0] for f in frames], float) - pixel_offset,
                        np.array([rows[f][1] for f in frames], bool), label,
                        np.array([rows[f][2] for f in frames], bool), None, tid,
                        {"source": tr.get("source", "")})
        dense = keys.interpolated(stop=stop, start=start, step=step)
        if len(dense):
            tracks.append(dense)

    if not tracks and root.find("image") is not None:
        tracks = _read_cvat_images(root, path, camera, pixel_offset, labels)
    return tracks


def _read_cvat_images(root: ET.Element, path: Path, camera: str, pixel_offset: float,
                      labels: tuple[str, ...] | None) -> list[BoxTrack]:
    by_label: dict[str, dict[int, tuple[list[float], bool]]] = {}
    for img in root.iter("image"):
        f = _int_attr(img, "id", path)
        for box in img.iter("box"):
            label = box.get("label", "")
            if labels is not None and label not in labels:
                continue
            entry = by_label.setdefault(label, {})
            if f in entry:
                raise InputError(f"image {f}: two '{label}' boxes; fbtrack expects one primary "
                                 "sample per frame (export CVAT for video to keep tracks)", path)
            entry[f] = (_box_coords(box, path, f"image {f}"), box.get("occluded") == "1")
    out = []
    for tid, (label, entry) in enumerate(by_label.items()):
        frames = np.array(sorted(entry), np.int64)
        out.append(BoxTrack(camera, frames,
                            np.array([entry[f][0] for f in frames]) - pixel_offset,
                            np.zeros(frames.size, bool), label,
                            np.array([entry[f][1] for f in frames]), None, tid))
    return out


def _f2(x: float) -> str:
    return f"{x:.2f}"


def write_cvat_video_xml(path: str | Path, tracks: list[BoxTrack], image_size: tuple[int, int],
                         frame_count: int, task_name: str, start_frame: int = 0,
                         source: str | None = None,
                         pixel_offset: float = CVAT_PIXEL_OFFSET,
                         close_tracks: bool = True, dumped: datetime | None = None) -> Path:
    """Write box tracks as a CVAT for video 1.1 export that CVAT can import.

    Parameters
    ----------
    path:
        Output ``.xml`` (written atomically).
    tracks:
        The tracks of one camera (one CVAT task per camera, as in the paper).
    image_size:
        (width, height) px of the video.
    frame_count:
        Number of video frames in the task (frames ``start_frame .. start_frame+frame_count-1``).
    task_name:
        The task name (put the camera name in it, e.g. ``"run12 front"``).
    start_frame:
        First video frame of the task.
    source:
        Video file name for ``<meta><source>``.
    pixel_offset:
        Added to every coordinate (see the module docstring).
    close_tracks:
        If a track's last entry is in view and before the task's last frame, add an
        ``outside="1"`` keyframe on the next frame (as CVAT does for single boxes), so that CVAT
        does not hold the box to the end of the video.
    dumped:
        The export time written in the meta (default: now); pass one for byte-identical files.

    The entries of a track are written as they are (in-betweens with ``keyframe="0"``), with
    CVAT's track meaning: a frame gap after an in-view keyframe is interpolated by CVAT, a gap
    after an ``outside`` one is absent. Coordinates have 2 decimals, as CVAT exports them.
    """
    cams = {t.camera for t in tracks if t.camera}
    if len(cams) > 1:
        raise ValueError(f"tracks of several cameras {sorted(cams)}; write one file per camera")
    if frame_count < 1:
        raise ValueError("frame_count must be >= 1")
    stop = start_frame + frame_count - 1
    w, h = (int(v) for v in image_size)
    labels = sorted({t.label for t in tracks}) or ["firebrand"]
    now = (dumped or datetime.now(UTC)).isoformat(timespec="seconds")
    out = io.StringIO()
    out.write('<?xml version="1.0" encoding="utf-8"?>\n<annotations>\n  <version>1.1</version>\n')
    out.write("  <meta>\n    <task>\n      <id>0</id>\n")
    out.write(f"      <name>{escape(task_name)}</name>\n      <size>{frame_count}</size>\n")
    out.write("      <mode>interpolation</mode>\n      <overlap>0</overlap>\n")
    out.write("      <bugtracker></bugtracker>\n      <flipped>False</flipped>\n")
    out.write(f"      <created>{now}</created>\n      <updated>{now}</updated>\n")
    out.write(f"      <start_frame>{start_frame}</start_frame>\n")
    out.write(f"      <stop_frame>{stop}</stop_frame>\n")
    out.write("      <frame_filter></frame_filter>\n      <labels>\n")
    for lab in labels:
        out.write(f"        <label>\n          <name>{escape(lab)}</name>\n"
                  "          <type>rectangle</type>\n          <attributes>\n"
                  "          </attributes>\n        </label>\n")
    out.write("      </labels>\n      <original_size>\n")
    out.write(f"        <width>{w}</width>\n        <height>{h}</height>\n")
    out.write("      </original_size>\n    </task>\n")
    out.write(f"    <dumped>{now}</dumped>\n")
    if source:
        out.write(f"    <source>{escape(source)}</source>\n")
    out.write("  </meta>\n")
    for idx, t in enumerate(tracks):
        out.write(f'  <track id="{idx}" label={quoteattr(t.label)} source="manual">\n')
        n = len(t)
        for i in range(n):
            f = int(t.frames[i])
            if f < start_frame or f > stop:
                raise ValueError(f"track {idx}: frame {f} outside the task {start_frame}..{stop}")
            xtl, ytl, xbr, ybr = (t.boxes[i] + pixel_offset) if not t.outside[i] else (
                np.nan_to_num(t.boxes[i], nan=0.0) + pixel_offset)
            out.write(f'    <box frame="{f}" keyframe="{int(t.keyframe[i])}" '
                      f'outside="{int(t.outside[i])}" occluded="{int(t.occluded[i])}" '
                      f'xtl="{_f2(xtl)}" ytl="{_f2(ytl)}" xbr="{_f2(xbr)}" ybr="{_f2(ybr)}" '
                      'z_order="0">\n    </box>\n')
            if close_tracks and i == n - 1 and not t.outside[i] and f + 1 <= stop:
                out.write(f'    <box frame="{f + 1}" keyframe="1" outside="1" '
                          f'occluded="{int(t.occluded[i])}" xtl="{_f2(xtl)}" ytl="{_f2(ytl)}" '
                          f'xbr="{_f2(xbr)}" ybr="{_f2(ybr)}" z_order="0">\n    </box>\n')
        out.write("  </track>\n")
    out.write("</annotations>\n")
    return atomic_write_text(path, out.getvalue())


# ----------------------------------------------------------------------------- MOT 1.1


def write_mot_csv(path: str | Path, tracks: list[BoxTrack],
                  pixel_offset: float = CVAT_PIXEL_OFFSET,
                  labels: list[str] | None = None) -> Path:
    """Write tracks as a MOT 1.1 ``gt.txt`` (atomically; a ``labels.txt`` beside it).

    MOT lists every frame on which an object is in view, so each track is first completed by
    :meth:`BoxTrack.interpolated` (CVAT's in-betweens between keyframes). Rows
    ``frame+1, track_id+1, x, y, w, h, 1, class_id, visibility`` for every in-view entry, sorted
    by frame then track; ``visibility`` is 0 for occluded boxes, else 1. ``class_id`` is the
    1-based index of the label in ``labels`` (default: the sorted labels).
    """
    path = Path(path)
    labels = labels or sorted({t.label for t in tracks}) or ["firebrand"]
    rows = []
    for idx, t in enumerate(tracks):
        if t.label not in labels:
            raise ValueError(f"label {t.label!r} not in labels {labels}")
        cls = labels.index(t.label) + 1
        t = t.interpolated()
        for i in np.flatnonzero(~t.outside):
            x0, y0, x1, y1 = t.boxes[i] + pixel_offset
            rows.append((int(t.frames[i]) + 1, idx + 1, x0, y0, x1 - x0, y1 - y0, cls,
                         0.0 if t.occluded[i] else 1.0))
    rows.sort(key=lambda r: (r[0], r[1]))
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    for fr, tid, x, y, w, h, cls, vis in rows:
        wr.writerow([fr, tid, repr(float(x)), repr(float(y)), repr(float(w)), repr(float(h)),
                     1, cls, repr(vis)])
    atomic_write_text(path, buf.getvalue())
    atomic_write_text(path.with_name("labels.txt"), "\n".join(labels) + "\n")
    return path


def read_mot_csv(path: str | Path, camera: str = "", pixel_offset: float = CVAT_PIXEL_OFFSET,
                 labels: list[str] | None = None) -> list[BoxTrack]:
    """Read a MOT 1.1 ground-truth file (``gt.txt``), 6 to 10 comma-separated columns.

    Frames become 0-based video frames (``frame - 1``). Rows whose 7th column (``not ignored``
    / ``conf``) is 0 are dropped. ``visibility`` (9th) below 0.5 marks the box occluded. Labels come
    from ``labels`` or a ``labels.txt`` beside the file (1-based ``class_id``), else
    ``"class<k>"``. Every row is a keyframe. As CVAT's MOT importer does, an ``outside``
    keyframe is added on the frame after each row that is followed by a gap, and after the last
    row, so the track keeps CVAT's meaning (absent where MOT lists nothing).

    Raises
    ------
    InputError
        Missing file, a row with fewer than 6 or more than 10 fields, a non-numeric field, a
        non-positive frame or box size, or a track with two rows on one frame; naming the line.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("MOT file not found", path)
    if labels is None and path.with_name("labels.txt").is_file():
        labels = [ln.strip() for ln in path.with_name("labels.txt").read_text().splitlines()
                  if ln.strip()]
    per_track: dict[int, dict[int, tuple[list[float], bool, int]]] = {}
    text = path.read_text(encoding="utf-8-sig")
    for line, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if not 6 <= len(row) <= 10:
            raise InputError(f"line {line}: {len(row)} fields; MOT rows have 6 to 10", path)
        try:
            vals = [float(v) for v in row]
        except ValueError:
            raise InputError(f"line {line}: non-numeric field in {','.join(row)!r}",
                             path) from None
        frame, tid, x, y, w, h = vals[:6]
        if frame < 1 or frame != int(frame):
            raise InputError(f"line {line}: frame {row[0].strip()} (MOT frames are 1-based "
                             "integers)", path)
        if w <= 0 or h <= 0:
            raise InputError(f"line {line}: box width and height must be > 0", path)
        if len(vals) >= 7 and vals[6] == 0:
            continue  # "ignored" in MOT ground truth
        cls = int(vals[7]) if len(vals) >= 8 else 1
        occluded = len(vals) >= 9 and vals[8] < 0.5
        entry = per_track.setdefault(int(tid), {})
        f = int(frame) - 1
        if f in entry:
            raise InputError(f"line {line}: track {int(tid)} has two rows on frame {int(frame)}",
                             path)
        box = [x - pixel_offset, y - pixel_offset, x + w - pixel_offset, y + h - pixel_offset]
        entry[f] = (box, occluded, cls)
    tracks = []
    for tid in sorted(per_track):
        entry = per_track[tid]
        frames = np.array(sorted(entry), np.int64)
        classes = {entry[f][2] for f in frames}
        if len(classes) > 1:
            raise InputError(f"track {tid} changes class_id ({sorted(classes)})", path)
        cls = classes.pop()
        label = (labels[cls - 1] if labels and 1 <= cls <= len(labels) else f"class{cls}")
        boxes = np.array([entry[f][0] for f in frames])
        occ = np.array([entry[f][1] for f in frames])
        ends = np.append(np.diff(frames) > 1, True)
        all_f = np.concatenate([frames, frames[ends] + 1])
        order = np.argsort(all_f, kind="stable")
        tracks.append(BoxTrack(camera, all_f[order], np.concatenate([boxes, boxes[ends]])[order],
                               np.concatenate([np.zeros(frames.size, bool),
                                               np.ones(int(ends.sum()), bool)])[order],
                               label, np.concatenate([occ, occ[ends]])[order], None, tid - 1))
    return tracks
