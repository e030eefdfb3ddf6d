"""Combustion phase per frame -- flaming, glowing (smouldering), burnout -- from HSV and flicker.

Two steps, the first called by the detector on every frame's region of interest:

1. :func:`colour_features` counts pixel classes in a BGR crop (OpenCV HSV units: H 0-179,
   S and V 0-255; thresholds in :class:`PhaseParams`, from physics.md section 5.3):

   - *flame*: yellow-orange (H 10-35, i.e. 20-70 deg), S >= 30, V >= 200, and the chroma of
     thermal emission (S >= 90) unless the red channel is clipped -- or V >= 243 and S <= 60
     whatever the hue, because a clipped flame core (R = G = B = 255) has S = 0 (a saturated
     green or blue at full V is not a flame). No emitter below ~2000 K is as blue as S < 90
     (linear B/R > ~0.35): warm-tinted smoke or ash over a lit wall is not flame;
   - *flame hue*: the upper quartile of the unclipped flame pixels' hue, a colour temperature:
     char at 900-1100 K is redder (H 10-12 through an sRGB-like sensor) than a 1300-1600 K
     soot flame (H 14-15), whatever the exposure;
   - *glow*: red-orange (H <= 15 or H >= 170), S >= 100, 30 <= V < 200 (char above the Draper
     point, dull red to orange, dim at an exposure set for the lit tunnel), and a chroma above
     the noise of the crop's border pixels;
   - *bright*: V >= 60; *luminous* = flame or glow.

2. :func:`classify_phases` turns per-camera, per-frame feature rows into one phase per frame
   on the common time grid:

   - per camera, flame evidence = colour (ramp of the flame fraction, scaled by 0.5 -> 1 as
     the flame hue goes from char-like to flame-like, so bright char-coloured pixels alone
     leave the score in the hysteresis band: uncertain, not flaming) plus temporal flicker
     (5-11 Hz power of the luminous-area series in a sliding window above the noise floor:
     flames flicker at f ~ 0.5 sqrt(g/D), 5-11 Hz for D = 2-10 cm; glowing char is steady),
     and glow evidence = ramp of the glow fraction;
   - views combined with the top view primary as in the paper; a side view supports flaming
     (weight ``side_weight``) when the flame is underneath the brand, hidden from the top;
     when the top view has no data the side views stand in for it;
   - scores: ``score_flaming`` = F, ``score_glowing`` = L (1 - F), ``score_burnout`` = 1 - L,
     with L the luminous evidence (flame or glow);
   - hysteresis (a phase is entered where its score exceeds ``enter`` for ``enter_frames``
     frames and extends while it stays above ``exit``; dips shorter than ``exit_frames`` are
     bridged), burnout needs ``burnout_min_seconds`` of darkness, and segments shorter than
     ``min_seconds`` are merged into their neighbours. Re-flaming (glowing -> flaming) is
     allowed; the whole series is seen at once, so transitions are not delayed by the
     debouncing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.config import settings_from_table
from fbtrack.errors import InputError

__all__ = [
    "FEATURE_NAMES",
    "PHASES",
    "PhaseParams",
    "classify_phases",
    "colour_features",
    "flicker_strength",
    "phase_durations",
]

PHASES = ("flaming", "glowing", "burnout")

#: Keys of :func:`colour_features` (and feature columns :func:`classify_phases` reads).
FEATURE_NAMES = ("flame_frac", "glow_frac", "mean_v", "max_v", "bright_area", "flame_area",
                 "glow_area", "luminous_area", "red_excess", "n_pixels", "flame_hue")


@dataclass(frozen=True)
class PhaseParams:
    """Thresholds of the phase classifier; settable from the experiment's ``[detect.phase]``.

    Pixel rules (OpenCV HSV: H 0-179, S and V 0-255)
    -----------------------------------------------
    flame_hue_min, flame_hue_max: yellow-orange hue band of flame pixels (10-35 = 20-70 deg).
    flame_s_min: least saturation of a flame pixel (30).
    flame_v_min: least value of a flame pixel (200).
    flame_s_thermal: least saturation (90) of a flame pixel whose red channel is not clipped
        (R < ``clipped_v``): thermal emission below ~2000 K has a linear B/R under ~0.15 through
        an sRGB-like sensor (S >= ~150 at gamma 2.2); 90 leaves room for a translucent flame
        over the background and 4:2:0 chroma. Warm-tinted smoke or ash over a lit wall (S
        30-70, the ``plate`` look's glowing frames) is not a flame. A clipped red channel
        hides the colour: such pixels need ``flame_s_min`` only.
    flame_hue_cool, flame_hue_hot: the ``flame_hue`` feature (upper quartile of the unclipped
        flame pixels' hue) mapped 0 -> 1 over 11 -> 14: a blackbody at 1000 K (char,
        emissivity 0.9) reads H 11 and a 1450 K soot flame H 14 at equal V through Gaussian
        R/G/B filters (600/540/460 nm, sd 40/40/30) white-balanced at 6500 K, gamma 2.2 (the
        tests). The colour evidence is scaled by 0.5 + 0.5 of it; a frame with no unclipped
        flame pixels keeps its evidence.
    clipped_v, clipped_s_max: a pixel with V >= clipped_v (243, 0.95 of full scale) and
        S <= clipped_s_max (60) is flame core whatever its hue (clipped pixels have S = 0).
        Only clipped regions that are flame cores count: see ``core_contact``.
    core_contact: least share (0.3) of a clipped region's outline (away from the crop border)
        that must touch flame-coloured pixels for it to count as a flame core; a white wall or
        LED strip behind the brand touches the flame along a small part only.
    glow_hue_max, glow_hue_wrap: red-orange glow hues are H <= glow_hue_max or H >= glow_hue_wrap
        (15 and 170).
    glow_s_min: least saturation of a glow pixel (100).
    glow_v_min, glow_v_max: value range of glow pixels (30 <= V < 200).
        physics.md proposes S >= 150 and V >= 60 as starting values to calibrate on labelled
        frames; on the twin's labelled frames (seed 3, validated on other seeds) the dimming
        char glows at S 100-165 and V 35-100 with the exposure fixed for the lit tunnel, and
        S >= 100, V >= 30 catch it.
    glow_chroma_min: least chroma (max - min of B, G, R; 12 levels) of a glow pixel. The limit
        rises with the noise: a glow pixel's chroma must also exceed the median chroma of the
        crop's border pixels (mostly background) by four robust sigmas, so sensor noise in dark
        pixels (high S, low chroma) is not taken for a dim glow.
    bright_v: value from which a pixel counts as bright (60; below it is burnt out).

    Evidence per frame and camera (fractions of the crop, or of the mask)
    -------------------------------------------------------------------
    flame_frac_lo, flame_frac_hi: flame fraction mapped linearly to colour evidence 0 -> 1
        (0.02, 0.10).
    flame_share_lo, flame_share_hi: the flame pixels' share of the luminous (flame or glow)
        pixels, mapped the same way (0.15, 0.40); the larger of the two evidences counts, the
        share only where there are at least ``min_area`` flame pixels. It does not depend on
        the ROI size.
    glow_frac_lo, glow_frac_hi: same for the glow fraction (0.003, 0.02): a few glowing
        pixels in the ROI mean the brand still burns.
    red_excess_lo, red_excess_hi: the ROI's redness (98th percentile of R - max(G, B)) above
        its border's, mapped to glow evidence (4, 12 levels); the larger of the two
        glow evidences counts. It sees a dim glow blended into the body at low resolution.
    flicker_lo_hz, flicker_hi_hz: flicker band (5-11 Hz).
    flicker_seconds: sliding window of the flicker spectrum (1.0 s).
    flicker_rel_lo, flicker_rel_hi: band RMS of the luminous area above the noise floor,
        relative to its mean, mapped to flicker evidence 0 -> 1 (0.04, 0.12).
    flicker_weight: share of flicker in the flame evidence (0.25; strong colour alone gives
        0.75, above ``enter``, also from a side view at ``side_weight``).
    min_area: pixels below which an area is too small to count (flicker, flame share) (4).
    side_weight: weight of the side views' evidence against the top view's (0.9).

    Decision
    --------
    smooth_seconds: running-median window of the scores (0.2 s).
    enter, exit: hysteresis thresholds on the scores (0.6, 0.4).
    enter_frames: frames above ``enter`` needed to enter a phase (3).
    exit_frames: frames below ``exit`` needed to leave it; shorter dips are bridged (10).
    burnout_min_seconds: darkness needed before burnout is declared (1.0 s).
    min_seconds: shortest phase segment; shorter ones merge into their neighbours (0.5 s).
    """

    flame_hue_min: float = 10.0
    flame_hue_max: float = 35.0
    flame_s_min: float = 30.0
    flame_v_min: float = 200.0
    flame_s_thermal: float = 90.0
    flame_hue_cool: float = 11.0
    flame_hue_hot: float = 14.0
    clipped_v: float = 243.0
    clipped_s_max: float = 60.0
    core_contact: float = 0.3
    glow_hue_max: float = 15.0
    glow_hue_wrap: float = 170.0
    glow_s_min: float = 100.0
    glow_v_min: float = 30.0
    glow_v_max: float = 200.0
    glow_chroma_min: float = 12.0
    bright_v: float = 60.0
    flame_frac_lo: float = 0.02
    flame_frac_hi: float = 0.10
    flame_share_lo: float = 0.15
    flame_share_hi: float = 0.40
    glow_frac_lo: float = 0.003
    glow_frac_hi: float = 0.02
    red_excess_lo: float = 4.0
    red_excess_hi: float = 12.0
    flicker_lo_hz: float = 5.0
    flicker_hi_hz: float = 11.0
    flicker_seconds: float = 1.0
    flicker_rel_lo: float = 0.04
    flicker_rel_hi: float = 0.12
    flicker_weight: float = 0.25
    min_area: float = 4.0
    side_weight: float = 0.9
    smooth_seconds: float = 0.2
    enter: float = 0.6
    exit: float = 0.4
    enter_frames: int = 3
    exit_frames: int = 10
    burnout_min_seconds: float = 1.0
    min_seconds: float = 0.5

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], path: str | Path | None = None) -> PhaseParams:
        """Validate a ``[detect.phase]`` table; unknown keys and bad values raise InputError."""
        params = cls(**settings_from_table(cls, table, "detect.phase", path))
        pairs = (("flame_hue_min", "flame_hue_max"), ("glow_v_min", "glow_v_max"),
                 ("flame_frac_lo", "flame_frac_hi"), ("glow_frac_lo", "glow_frac_hi"),
                 ("flame_share_lo", "flame_share_hi"), ("red_excess_lo", "red_excess_hi"),
                 ("flicker_lo_hz", "flicker_hi_hz"), ("flicker_rel_lo", "flicker_rel_hi"),
                 ("flame_hue_cool", "flame_hue_hot"), ("exit", "enter"))
        for lo, hi in pairs:
            if getattr(params, lo) >= getattr(params, hi):
                raise InputError(f"[detect.phase] {lo} must be below {hi}", path)
        if params.enter > 1.0 or params.flicker_weight > 1.0 or params.side_weight > 1.0:
            raise InputError("[detect.phase] enter, flicker_weight and side_weight must be "
                             "<= 1", path)
        return params


# --------------------------------------------------------------------------------------------
# Per-frame colour features
# --------------------------------------------------------------------------------------------

def colour_features(bgr_crop: np.ndarray, mask: np.ndarray | None = None,
                    params: PhaseParams | None = None) -> dict[str, float]:
    """Colour features of one region of interest.

    Parameters
    ----------
    bgr_crop: (h, w, 3) ``uint8`` BGR pixels of the ROI.
    mask: (h, w) bool, the pixels to consider (e.g. the brand and its flame, when the
        background is bright); None: the whole crop.
    params: the pixel thresholds (default :class:`PhaseParams`).

    Returns
    -------
    ``flame_frac``, ``glow_frac``: fractions (0-1) of the considered pixels that are flame- /
    glow-coloured; ``mean_v``, ``max_v``: value (0-255) statistics; ``bright_area``,
    ``flame_area``, ``glow_area``, ``luminous_area``: pixel counts (V >= ``bright_v``, flame,
    glow, flame or glow); ``red_excess``: 98th percentile of R - max(G, B) of the considered
    pixels minus the same, robustly estimated, over the crop's border, or minus 0 where the
    border is bluer than neutral (grey levels; sensor noise cancels); ``n_pixels``: pixels
    considered; ``flame_hue``: 75th percentile of the hue (OpenCV, 0-179) of the flame pixels
    whose red channel is not clipped, NaN with fewer than ``min_area`` of them. With no
    pixels the fractions and value statistics are NaN.
    """
    import cv2

    p = params or PhaseParams()
    crop = np.asarray(bgr_crop)
    if crop.ndim != 3 or crop.shape[2] != 3 or crop.dtype != np.uint8:
        raise ValueError(f"bgr_crop must be (h, w, 3) uint8, got {crop.shape} {crop.dtype}")
    if crop.size == 0:
        return _empty_features()
    hsv = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    m = np.ones(crop.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != crop.shape[:2]:
        raise ValueError(f"mask shape {m.shape} does not match the crop {crop.shape[:2]}")
    n = int(np.count_nonzero(m))
    if n == 0:
        return _empty_features()
    red_clipped = crop[..., 2] >= p.clipped_v
    hue_flame = ((h >= p.flame_hue_min) & (h <= p.flame_hue_max) & (s >= p.flame_s_min)
                 & (v >= p.flame_v_min) & ((s >= p.flame_s_thermal) | red_clipped))
    clipped = (v >= p.clipped_v) & (s <= p.clipped_s_max)
    flame = hue_flame | _flame_cores(clipped, hue_flame, p.core_contact)
    # Chroma (max - min of B, G, R) of a dim glow is small, and sensor noise in dark pixels has
    # a large saturation but a small chroma: the glow must stand out of the noise chroma of the
    # crop's border (mostly background), not only pass fixed S and V limits.
    chroma = v.astype(np.int32) * s.astype(np.int32) // 255
    glow = (((h <= p.glow_hue_max) | (h >= p.glow_hue_wrap)) & (s >= p.glow_s_min)
            & (v >= p.glow_v_min) & (v < p.glow_v_max)
            & (chroma >= _noise_chroma(chroma, p.glow_chroma_min))) & ~flame
    flame &= m
    glow &= m
    # Redness of the brightest-red pixels above the background's: a region statistic that sees
    # a dim, sub-pixel glow (blended with the dark body at low resolution) that no single pixel
    # passes the glow rule for.
    b, g, r = (crop[..., i].astype(np.int16) for i in range(3))
    redness = r - np.maximum(g, b)
    red_top = float(np.percentile(redness[m], 98))
    if min(redness.shape) >= 5:
        ring = np.concatenate([redness[0], redness[-1], redness[1:-1, 0], redness[1:-1, -1]])
        # The border's own 98th percentile, from its median and robust sigma (a Gaussian's
        # p98 is 2.05 sigma up), so that noise cancels and a few glowing border pixels do not
        # raise it.
        med = float(np.median(ring))
        red_bg = med + 2.05 * 1.4826 * float(np.median(np.abs(ring - med)))
    else:
        red_bg = 0.0
    v = v[m]
    n_flame = int(np.count_nonzero(flame))
    # Colour temperature of the flame pixels the sensor did not clip: their hue's upper quartile
    # (a flame's hotter parts; char at 900-1100 K is redder than a 1300-1600 K soot flame).
    thermal = flame & hue_flame & ~red_clipped
    flame_hue = (float(np.percentile(h[thermal], 75)) if np.count_nonzero(thermal) >= p.min_area
                 else float("nan"))
    n_glow = int(np.count_nonzero(glow))
    return {
        "flame_frac": n_flame / n,
        "glow_frac": n_glow / n,
        "mean_v": float(v.mean()),
        "max_v": float(v.max()),
        "bright_area": float(np.count_nonzero(v >= p.bright_v)),
        "flame_area": float(n_flame),
        "glow_area": float(n_glow),
        "luminous_area": float(n_flame + n_glow),
        # Above the border's redness, or above neutral where the border is bluer than neutral:
        # a black (burnt-out) body on a bluish wall is no redder than grey (L100's left view).
        "red_excess": red_top - max(red_bg, 0.0),
        "n_pixels": float(n),
        "flame_hue": flame_hue,
    }


def _noise_chroma(chroma: np.ndarray, floor: float) -> float:
    """Least chroma of a glow pixel: ``floor``, or the border pixels' median chroma plus four
    robust sigmas where noise is stronger (a few glowing pixels on the border do not move it)."""
    if min(chroma.shape) < 5:
        return floor
    ring = np.concatenate([chroma[0], chroma[-1], chroma[1:-1, 0], chroma[1:-1, -1]])
    med = float(np.median(ring))
    mad = float(np.median(np.abs(ring - med)))
    return max(floor, med + 4.0 * 1.4826 * mad)


def _flame_cores(clipped: np.ndarray, hue_flame: np.ndarray, contact: float) -> np.ndarray:
    """The clipped (white) regions that are flame cores: those whose outline, away from the crop
    border, lies against flame-coloured pixels for at least ``contact`` of its length, and
    which run along the crop border for no longer than inside it. A clipped region inside a
    flame envelope passes; a white wall or LED strip behind the brand does not (it runs out of
    the crop and only part of its outline touches the flame), nor does one with no flame
    colour around it at all.
    """
    import cv2

    if not clipped.any():
        return clipped
    n, labels = cv2.connectedComponents(clipped.astype(np.uint8), connectivity=8)
    kernel = np.ones((3, 3), np.uint8)
    inner = clipped & ~cv2.erode(clipped.astype(np.uint8), kernel,
                                 borderType=cv2.BORDER_REPLICATE).astype(bool)
    border = np.zeros_like(clipped)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    outline = inner & ~border
    near_flame = cv2.dilate(hue_flame.astype(np.uint8), kernel).astype(bool)
    total = np.bincount(labels[outline], minlength=n)
    touching = np.bincount(labels[outline & near_flame], minlength=n)
    on_border = np.bincount(labels[clipped & border], minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        # Mostly against flame colour, and mostly inside the crop: a wall runs out of it.
        keep = (touching / total >= contact) & (on_border <= total)
    # A region that fills the crop to its border everywhere: a core if flame colour is present.
    keep |= (total == 0) & bool(hue_flame.any())
    keep[0] = False
    return keep[labels]


def _empty_features() -> dict[str, float]:
    nan = float("nan")
    return {"flame_frac": nan, "glow_frac": nan, "mean_v": nan, "max_v": nan,
            "bright_area": 0.0, "flame_area": 0.0, "glow_area": 0.0, "luminous_area": 0.0,
            "red_excess": nan, "n_pixels": 0.0, "flame_hue": nan}


# --------------------------------------------------------------------------------------------
# Flicker
# --------------------------------------------------------------------------------------------

def flicker_strength(area: np.ndarray, fps: float, band: tuple[float, float] = (5.0, 11.0),
                     window_s: float = 1.0, min_area: float = 4.0) -> np.ndarray:
    """Relative flicker of an area series: band RMS above the noise floor / mean area.

    Parameters
    ----------
    area: (T,) pixel counts per frame (NaN where unknown).
    fps: frame rate (Hz) of the series.
    band: flicker band (Hz).
    window_s: sliding-window length (s), centred on each frame; at least 16 frames.
    min_area: a window whose mean area is below this gives 0 (nothing to flicker).

    Returns
    -------
    (T,) relative RMS (dimensionless; a sinusoid of amplitude A about a mean m gives
    A / (m sqrt 2)); NaN where more than a third of a window is unknown.

    The noise floor is the mean power of the bins outside the band (+-1 Hz) above 2 Hz, so
    white noise (sensor noise, pixel-count jitter) contributes about nothing, and slow changes
    (tumbling, dimming, drift) fall below the band and are removed with a linear trend.
    """
    x = np.asarray(area, float)
    T = len(x)
    out = np.full(T, np.nan)
    n = min(T, max(16, int(round(window_s * fps))))
    if n < 8:
        return out
    valid = np.isfinite(x)
    if not valid.any():
        return out
    idx = np.arange(T)
    filled = np.interp(idx, idx[valid], x[valid]) if not valid.all() else x
    freqs = np.fft.rfftfreq(n, 1.0 / fps)
    in_band = (freqs >= band[0]) & (freqs <= band[1])
    floor_bins = ((freqs > 2.0) & ((freqs < band[0] - 1.0) | (freqs > band[1] + 1.0))
                  & (freqs < fps / 2.0))
    w = np.hanning(n + 2)[1:-1]          # no zero end points: every sample counts
    s2 = float((w ** 2).sum())
    t = np.arange(n) - (n - 1) / 2.0
    # Windows of n frames centred on each frame (clamped at the ends), all at once.
    starts = np.clip(idx - n // 2, 0, T - n)
    windows = np.lib.stride_tricks.sliding_window_view(filled, n)[starts]      # (T, n)
    known = np.lib.stride_tricks.sliding_window_view(valid, n)[starts].sum(axis=1)
    m = windows.mean(axis=1)
    slope = ((windows - m[:, None]) @ t) / float(t @ t)
    y = (windows - m[:, None] - slope[:, None] * t[None, :]) * w[None, :]
    # One-sided power per bin, scaled so that the band sum is the band's variance.
    power = np.abs(np.fft.rfft(y, axis=1)) ** 2 * (2.0 / (n * s2))
    floor = power[:, floor_bins].mean(axis=1) if floor_bins.any() else np.zeros(T)
    # Excess over the floor summed before clipping (clipping per bin would bias white noise
    # upwards), then averaged over half a window (a single periodogram is noisy).
    excess = power[:, in_band].sum(axis=1) - in_band.sum() * floor
    k = max(1, n // 2)
    excess = np.convolve(np.pad(excess, (k // 2, k - 1 - k // 2), mode="edge"),
                         np.ones(k) / k, mode="valid")
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.sqrt(np.clip(excess, 0.0, None)) / m
    out = np.where(m < min_area, 0.0, rel)
    out[known < (2 * n) / 3] = np.nan
    return out


# --------------------------------------------------------------------------------------------
# Classification
# --------------------------------------------------------------------------------------------

def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.clip((np.asarray(x, float) - lo) / (hi - lo), 0.0, 1.0)


def _running_median(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or len(x) == 0:
        return x
    s = pd.Series(x)
    return s.rolling(k, center=True, min_periods=1).median().to_numpy()


def _camera_evidence(df: pd.DataFrame, fps: float, p: PhaseParams) -> pd.DataFrame:
    """Flame and glow evidence (0-1) per frame of one camera (rows on its frame grid)."""
    n_pix = df["n_pixels"].to_numpy(float) if "n_pixels" in df else np.ones(len(df))
    have = np.isfinite(df["flame_frac"].to_numpy(float)) & (n_pix > 0)
    colour_f = _ramp(df["flame_frac"], p.flame_frac_lo, p.flame_frac_hi)
    if "flame_area" in df and "luminous_area" in df:
        # The flame's share of the luminous pixels does not depend on the ROI size: a small,
        # dying flame over a large glowing brand still shows, hot specks on char do not.
        fa = df["flame_area"].to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = fa / df["luminous_area"].to_numpy(float)
        share_ev = np.where(fa >= p.min_area, _ramp(share, p.flame_share_lo, p.flame_share_hi),
                            0.0)
        colour_f = np.fmax(colour_f, share_ev)
    if "flame_hue" in df:
        # Char-coloured flame pixels (a cool colour temperature) do not prove a flame: their
        # colour evidence is halved, into the hysteresis band, unless the hue is hot; an
        # unknown hue (no unclipped flame pixels) leaves it as it is.
        hue = df["flame_hue"].to_numpy(float)
        hot = np.where(np.isfinite(hue), _ramp(hue, p.flame_hue_cool, p.flame_hue_hot), 1.0)
        colour_f = colour_f * (0.5 + 0.5 * hot)
    colour_f = np.where(have, colour_f, np.nan)
    colour_g = _ramp(df["glow_frac"], p.glow_frac_lo, p.glow_frac_hi)
    if "red_excess" in df:
        red = np.nan_to_num(df["red_excess"].to_numpy(float), nan=0.0)
        colour_g = np.fmax(colour_g, _ramp(red, p.red_excess_lo, p.red_excess_hi))
    colour_g = np.where(have, colour_g, np.nan)
    if "luminous_area" in df:
        area = df["luminous_area"].to_numpy(float)
    else:
        area = (df["flame_frac"] * n_pix).to_numpy(float)
    area = np.where(have, area, np.nan)
    flick = flicker_strength(area, fps, (p.flicker_lo_hz, p.flicker_hi_hz), p.flicker_seconds,
                             p.min_area)
    flick_ev = np.where(np.isfinite(flick), _ramp(flick, p.flicker_rel_lo, p.flicker_rel_hi),
                        0.0)
    # Flicker supports flame evidence only where the view sees some flame colour at all: a
    # flickering reflection or ember in a dark ROI is not a flaming brand.
    flame = np.where(have, (1.0 - p.flicker_weight) * colour_f
                     + p.flicker_weight * flick_ev * (colour_f > 0), np.nan)
    return pd.DataFrame({"flame": flame, "glow": colour_g, "flicker": flick}, index=df.index)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of True in a bool array."""
    e = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(e == 1)[0].tolist(), np.nonzero(e == -1)[0].tolist(),
                    strict=True))


def _hysteresis(score: np.ndarray, enter: float, exit_: float, enter_frames: int,
                exit_frames: int, min_frames: int = 1) -> np.ndarray:
    """Frames in a phase: runs above ``exit_`` holding >= ``enter_frames`` frames above
    ``enter``, with dips below ``exit_`` shorter than ``exit_frames`` bridged, and the
    resulting runs at least ``min_frames`` long."""
    s = np.nan_to_num(score, nan=0.0)
    strong = s >= enter
    weak = s >= exit_
    out = np.zeros(len(s), bool)
    for a, b in _runs(weak):
        seg = strong[a:b]
        if any(y - x >= enter_frames for x, y in _runs(seg)):
            out[a:b] = True
    # Bridge short dips between phase runs.
    runs = _runs(out)
    for (_a0, b0), (a1, _b1) in zip(runs[:-1], runs[1:], strict=True):
        if a1 - b0 < exit_frames:
            out[b0:a1] = True
    for a, b in _runs(out):
        if b - a < min_frames:
            out[a:b] = False
    return out


def _merge_short(labels: np.ndarray, min_frames: int) -> np.ndarray:
    """Merge segments shorter than ``min_frames`` into their neighbours (shortest first)."""
    lab = labels.copy()
    while True:
        change = np.nonzero(np.diff(lab) != 0)[0] + 1
        bounds = np.concatenate([[0], change, [len(lab)]])
        segs = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        if len(segs) <= 1:
            return lab
        lengths = [b - a for a, b in segs]
        i = int(np.argmin(lengths))
        if lengths[i] >= min_frames:
            return lab
        a, b = segs[i]
        if i == 0:
            lab[a:b] = lab[segs[1][0]]
        elif i == len(segs) - 1:
            lab[a:b] = lab[segs[-2][0]]
        else:
            left, right = segs[i - 1], segs[i + 1]
            # Absorbed by the longer neighbour (both sides, if they are the same phase).
            take = left if (left[1] - left[0]) >= (right[1] - right[0]) else right
            lab[a:b] = lab[take[0]]


def classify_phases(features: pd.DataFrame, fps: float, params: PhaseParams | None = None,
                    primary: str = "top") -> pd.DataFrame:
    """Combustion phase per frame from per-camera colour features.

    Parameters
    ----------
    features: one row per camera and frame with columns ``camera``, ``frame``, ``time`` (s
        since insertion, synchronised) and the :data:`FEATURE_NAMES` of :func:`colour_features`
        (at least ``flame_frac``, ``glow_frac``; ``luminous_area`` and ``n_pixels`` are used
        when present). Rows with NaN features (no detection, occluded) carry no evidence.
    fps: frame rate (Hz) of the time grid.
    params: thresholds (default :class:`PhaseParams`).
    primary: the camera whose view decides (the top view, as in the paper); the others
        support flaming and veto burnout with weight ``side_weight``, and stand in for it
        where it has no data.

    Returns
    -------
    One row per frame of the common time grid (step 1/fps from the first to the last time):
    ``time`` (s), ``phase`` (flaming | glowing | burnout), ``score_flaming``,
    ``score_glowing``, ``score_burnout`` (0-1) and ``n_views`` (cameras with data).
    """
    p = params or PhaseParams()
    need = {"camera", "time", "flame_frac", "glow_frac"}
    missing = need - set(features.columns)
    if missing:
        raise ValueError(f"features lack columns {sorted(missing)}")
    cols = ["time", "phase", "score_flaming", "score_glowing", "score_burnout", "n_views"]
    df = features[np.isfinite(features["time"].to_numpy(float))]
    if df.empty:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in cols}).astype(
            {"phase": object})
    k = np.round(df["time"].to_numpy(float) * fps).astype(np.int64)
    k0, k1 = int(k.min()), int(k.max())
    grid = np.arange(k0, k1 + 1)
    T = len(grid)
    flame: dict[str, np.ndarray] = {}
    glow: dict[str, np.ndarray] = {}
    for cam, g in df.assign(_k=k).groupby("camera", sort=False):
        g = g.sort_values("_k").drop_duplicates("_k", keep="last")
        full = g.set_index("_k").reindex(grid)
        ev = _camera_evidence(full, fps, p)
        flame[str(cam)] = ev["flame"].to_numpy(float)
        glow[str(cam)] = ev["glow"].to_numpy(float)
    cams = list(flame)
    sides = [c for c in cams if c != primary]

    def combine(ev: dict[str, np.ndarray]) -> np.ndarray:
        side = (np.nanmax(np.stack([ev[c] for c in sides]), axis=0)
                if sides and not all(np.isnan(ev[c]).all() for c in sides)
                else np.full(T, np.nan))
        if primary in ev:
            top = ev[primary]
            with np.errstate(invalid="ignore"):
                both = np.fmax(top, p.side_weight * side)
            return np.where(np.isfinite(top), both, side)
        return side

    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN frames
            lum_ev = {c: np.fmax(flame[c], glow[c]) for c in cams}
            F = combine(flame)
            L = np.fmax(combine(lum_ev), F)
    n_views = np.sum([np.isfinite(flame[c]) for c in cams], axis=0)
    # Frames without any view hold the neighbouring evidence (interpolated).
    idx = np.arange(T)
    for arr in (F, L):
        ok = np.isfinite(arr)
        if ok.any() and not ok.all():
            arr[~ok] = np.interp(idx[~ok], idx[ok], arr[ok])
        elif not ok.any():
            arr[:] = 0.0
    win = max(1, int(round(p.smooth_seconds * fps)) | 1)
    F = _running_median(F, win)
    L = _running_median(np.maximum(L, F), win)
    score_f = F
    score_b = 1.0 - L
    score_g = L * (1.0 - F)

    flaming = _hysteresis(score_f, p.enter, p.exit, p.enter_frames, p.exit_frames)
    burnt = _hysteresis(score_b, p.enter, p.exit, p.enter_frames, p.exit_frames,
                        min_frames=int(round(p.burnout_min_seconds * fps)))
    labels = np.where(flaming, 0, np.where(burnt, 2, 1))
    labels = _merge_short(labels, max(1, int(round(p.min_seconds * fps))))
    return pd.DataFrame({
        "time": grid / fps,
        "phase": np.asarray(PHASES, dtype=object)[labels],
        "score_flaming": score_f,
        "score_glowing": score_g,
        "score_burnout": score_b,
        "n_views": n_views.astype(int),
    })


def phase_durations(phases: pd.DataFrame, fps: float) -> dict[str, float]:
    """Total time (s) in each phase of a :func:`classify_phases` table (sums of segments, so a
    re-flame adds to the flaming time)."""
    counts = phases["phase"].value_counts()
    return {ph: float(counts.get(ph, 0)) / fps for ph in PHASES}
