"""Writing the twin's videos: H.264 (libx264) yuv420p mp4 through PyAV, one BGR frame at a time.

Frame ``k`` gets the presentation timestamp ``k / fps`` exactly (stream time base ``1 / fps``, no
B-frames, so decode order is presentation order and the first pts is 0). The group of pictures is
short (``gop`` frames, default 1 s) so that a reader can seek to any second cheaply. The file is
written under a temporary sibling name and renamed onto ``path`` only when :meth:`close` has
flushed the encoder, so a crashed render never leaves a truncated video behind.

If this PyAV build has no libx264 the writer falls back to MPEG-4 part 2 (``mpeg4``) at a high
bit rate; :attr:`VideoWriter.codec` says which one was used.
"""

from __future__ import annotations

import os
import secrets
from fractions import Fraction
from pathlib import Path

import numpy as np

from fbtrack.errors import InputError

__all__ = ["VideoWriter", "codec_available", "default_codec"]


def codec_available(name: str) -> bool:
    """Whether PyAV can encode with codec ``name`` (e.g. ``"libx264"``)."""
    import av

    try:
        av.codec.Codec(name, "w")
    except Exception:  # PyAV raises UnknownCodecError / ValueError depending on the version
        return False
    return True


def default_codec() -> str:
    """``"libx264"`` when available, else ``"mpeg4"``."""
    return "libx264" if codec_available("libx264") else "mpeg4"


def _rate(fps: float) -> Fraction:
    """The frame rate as an exact fraction (30 -> 30/1, 29.97 -> 2997/100)."""
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"frame rate must be positive and finite, got {fps!r}")
    return Fraction(fps).limit_denominator(1001)


class VideoWriter:
    """Streaming mp4 writer: ``write(frame)`` per BGR ``uint8`` frame (H, W, 3), then ``close()``.

    Parameters
    ----------
    path: the final ``.mp4`` path (parents are created).
    size: (width, height) in px; every frame must have this size.
    fps: frame rate, 1/s; frame ``k`` gets pts ``k / fps``.
    crf: x264 constant rate factor (lower = better; 18-23 is visually near-lossless here).
    preset: x264 speed preset.
    gop: key-frame interval in frames (``None``: one per second).
    codec: force a codec (``"libx264"`` or ``"mpeg4"``); default :func:`default_codec`.
    threads: encoder threads (0 = let the encoder choose).

    Use as a context manager: on an exception the temporary file is removed and nothing is
    written at ``path``.
    """

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float = 30.0, *,
                 crf: int = 20, preset: str = "veryfast", gop: int | None = None,
                 codec: str | None = None, threads: int = 0) -> None:
        import av

        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        w, h = self.size
        if w <= 0 or h <= 0:
            raise InputError(f"video size must be positive, got {size!r}", self.path)
        self.rate = _rate(fps)
        self.codec = codec or default_codec()
        if not codec_available(self.codec):
            raise InputError(f"video codec {self.codec!r} is not available in this PyAV build",
                             self.path)
        # 4:2:0 needs even sizes; an odd size (unusual scales) keeps full chroma instead.
        self.pix_fmt = "yuv420p" if (w % 2 == 0 and h % 2 == 0) else "yuv444p"
        if self.codec == "mpeg4" and self.pix_fmt != "yuv420p":
            raise InputError(f"mpeg4 fallback needs an even video size, got {w}x{h}", self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(
            f".{self.path.stem}.tmp-{secrets.token_hex(4)}{self.path.suffix or '.mp4'}")
        self.frames_written = 0
        self._closed = False
        try:
            self._container = av.open(str(self._tmp), mode="w", format="mp4")
        except Exception as exc:
            raise InputError(f"cannot create video: {exc}", self.path) from None
        stream = self._container.add_stream(self.codec, rate=self.rate)
        stream.width, stream.height = w, h
        stream.pix_fmt = self.pix_fmt
        gop = int(gop) if gop else max(1, int(round(float(self.rate))))
        cc = stream.codec_context
        cc.time_base = 1 / self.rate
        cc.gop_size = gop
        cc.max_b_frames = 0
        cc.thread_count = int(threads)
        cc.thread_type = "AUTO"
        # The decoder must use the same matrix and range as cv2.COLOR_BGR2YUV_I420 (BT.601,
        # limited range); tagging the stream makes every reader agree.
        cc.color_range = 1          # AVCOL_RANGE_MPEG (tv)
        cc.colorspace = 6           # AVCOL_SPC_SMPTE170M (BT.601)
        cc.color_primaries = 6
        cc.color_trc = 6
        if self.codec == "libx264":
            stream.options = {
                "crf": str(int(crf)),
                "preset": preset,
                # Fixed key-frame interval and no scene-cut key frames: predictable seeking.
                "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:bframes=0",
            }
        else:
            stream.bit_rate = int(0.6 * w * h * float(self.rate))
        self._stream = stream

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- writing -----------------------------------------------------------------------------
    def write(self, frame: np.ndarray) -> None:
        """Encode one BGR ``uint8`` frame (H, W, 3) with pts ``frames_written / fps``."""
        import av
        import cv2

        if self._closed:
            raise RuntimeError("VideoWriter is closed")
        w, h = self.size
        if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
            raise ValueError(f"frame must be uint8 ({h}, {w}, 3), got {frame.dtype} "
                             f"{frame.shape}")
        if self.pix_fmt == "yuv420p":
            # OpenCV's SIMD conversion is several times faster than swscale from bgr24.
            yuv = cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420)
            vf = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        else:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="bgr24")
            vf = vf.reformat(format=self.pix_fmt)
        vf.pts = self.frames_written
        vf.time_base = 1 / self.rate
        for packet in self._stream.encode(vf):
            self._container.mux(packet)
        self.frames_written += 1

    def close(self) -> Path:
        """Flush the encoder, close the file and move it onto :attr:`path`. Returns the path."""
        if self._closed:
            return self.path
        if self.frames_written == 0:
            self.abort()
            raise RuntimeError(f"{self.path}: no frames were written; a video needs at least one")
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
            self._container.close()
        except Exception:
            self.abort()
            raise
        self._closed = True
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Close without publishing: the temporary file is removed, :attr:`path` is untouched."""
        if self._closed:
            return
        self._closed = True
        try:
            self._container.close()
        except Exception:  # the container may be half-initialised; removal is what matters
            pass
        self._tmp.unlink(missing_ok=True)
