"""Combustion-phase classification: pixel rules, flicker, hysteresis, and whole flights.

The flights are constructed colour crops per camera and frame (flaming with 5-11 Hz flicker ->
glowing -> re-flame -> glowing -> burnout; a spell where the flame is underneath the brand,
hidden from the top view; frames without detection), so every frame's true phase is known.
"""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from fbtrack.detect.phase import (
    FEATURE_NAMES,
    PhaseParams,
    classify_phases,
    colour_features,
    flicker_strength,
    phase_durations,
)
from fbtrack.errors import InputError

FPS = 30.0


def hsv_pixel(h: float, s: float, v: float) -> np.ndarray:
    """BGR uint8 of an OpenCV-HSV colour."""
    px = np.array([[[h, s, v]]], np.uint8)
    return cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0]


# ------------------------------------------------------------------------- pixel features

def test_colour_features_counts_pixel_classes() -> None:
    crop = np.zeros((10, 20, 3), np.uint8)
    crop[:] = hsv_pixel(100, 20, 90)           # bluish grey background: bright, not luminous
    crop[0:2, :] = hsv_pixel(22, 200, 250)     # 40 flame (yellow-orange, 44 deg)
    crop[2, :10] = (255, 255, 255)             # 10 clipped core: S = 0 but flame
    crop[3:5, :] = hsv_pixel(5, 230, 150)      # 40 glow (red-orange, mid V)
    crop[5, :5] = hsv_pixel(5, 230, 25)        # 5 too dark to glow
    crop[6, :5] = hsv_pixel(60, 230, 250)      # 5 green: neither
    f = colour_features(crop)
    assert set(f) == set(FEATURE_NAMES)
    assert f["n_pixels"] == 200
    assert f["flame_area"] == 50 and f["flame_frac"] == pytest.approx(0.25)
    assert f["glow_area"] == 40 and f["glow_frac"] == pytest.approx(0.20)
    assert f["luminous_area"] == 90
    assert f["max_v"] == 255
    v = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)[..., 2]
    assert f["mean_v"] == pytest.approx(v.mean())
    assert f["bright_area"] == np.count_nonzero(v >= 60)
    # A mask restricts the counts (the glow rows only).
    mask = np.zeros((10, 20), bool)
    mask[3:5] = True
    g = colour_features(crop, mask)
    assert g["n_pixels"] == 40 and g["glow_frac"] == 1.0 and g["flame_frac"] == 0.0
    # Nothing selected: NaN fractions, zero areas.
    e = colour_features(crop, np.zeros((10, 20), bool))
    assert np.isnan(e["flame_frac"]) and e["luminous_area"] == 0
    with pytest.raises(ValueError):
        colour_features(crop[..., 0])


def test_hue_boundaries_follow_params() -> None:
    crop = np.zeros((1, 3, 3), np.uint8)
    crop[0, 0] = hsv_pixel(9, 200, 230)     # just below the flame hue band
    crop[0, 1] = hsv_pixel(10, 200, 230)    # on the lower edge
    crop[0, 2] = hsv_pixel(175, 200, 120)   # red across the hue wrap: glow
    f = colour_features(crop)
    assert f["flame_area"] == 1 and f["glow_area"] == 1
    f = colour_features(crop, params=PhaseParams(flame_hue_min=5.0))
    assert f["flame_area"] == 2


def test_white_wall_is_not_flame_but_a_flame_core_is() -> None:
    """Clipped white counts as flame only inside a flame envelope, not as a wall behind it."""
    crop = np.full((40, 40, 3), 60, np.uint8)
    crop[:, 30:] = 252                                    # a white wall / LED strip at the side
    flame = np.zeros((40, 40), np.uint8)
    cv2.circle(flame, (15, 20), 8, 1, -1)
    crop[flame.astype(bool)] = hsv_pixel(20, 200, 240)    # yellow-orange envelope
    core = np.zeros((40, 40), np.uint8)
    cv2.circle(core, (15, 20), 4, 1, -1)
    crop[core.astype(bool)] = 255                         # clipped core
    f = colour_features(crop)
    assert f["flame_area"] == np.count_nonzero(flame)     # envelope + core, not the wall
    # The wall touching the flame still is not a core: most of its outline faces grey.
    crop[:, 22:30] = 252
    g = colour_features(crop)
    assert g["flame_area"] < np.count_nonzero(flame)


def test_dark_noise_is_not_glow_but_a_dim_glow_is() -> None:
    rng = np.random.default_rng(0)
    noise = np.clip(rng.normal(35, 7, (40, 40, 3)), 0, 255).astype(np.uint8)
    f = colour_features(noise)
    assert f["glow_frac"] < 0.003 and abs(f["red_excess"]) < 4.0
    dim = noise.copy()
    patch = (slice(16, 22), slice(16, 24))
    dim[patch] = np.clip(dim[patch].astype(int) + np.array([-8, -8, 30]), 0, 255)
    g = colour_features(dim)
    assert g["red_excess"] > 12.0


def test_a_black_body_on_a_bluish_wall_is_not_red_but_a_glow_there_is() -> None:
    """R - max(G, B) of a black body is 0, of a bluish wall ~-10: the body is no redder than
    grey (L100's burnt-out body before the left view's wall read as 0.8 s of glowing)."""
    rng = np.random.default_rng(1)
    wall = np.clip(rng.normal(0, 1.5, (40, 40, 3)) + [150, 140, 128], 0, 255).astype(np.uint8)
    body = np.zeros((40, 40), np.uint8)
    cv2.rectangle(body, (12, 14), (27, 25), 1, -1)
    crop = wall.copy()
    crop[body.astype(bool)] = np.clip(rng.normal(8, 1.5, (int(body.sum()), 3)), 0, 255)
    mask = body.astype(bool)
    f = colour_features(crop, mask)
    assert f["red_excess"] < PhaseParams().red_excess_lo
    glowing = crop.copy()
    glowing[16:22, 16:24] = np.clip(glowing[16:22, 16:24].astype(int) + [0, 2, 25], 0, 255)
    g = colour_features(glowing, mask)
    assert g["red_excess"] > PhaseParams().red_excess_hi


# ------------------------------------------------------- thermal colour: flame vs char vs smoke

_LAM = np.linspace(380e-9, 780e-9, 401)
#: An sRGB-like sensor: Gaussian R, G, B filters (centre, sd; nm), white balanced at 6500 K.
_FILTERS = np.stack([np.exp(-0.5 * ((_LAM * 1e9 - c) / w) ** 2)
                     for c, w in ((600, 40), (540, 40), (460, 30))])


def _planck(T: float) -> np.ndarray:
    return 1.0 / (_LAM ** 5 * np.expm1(1.438777e-2 / (_LAM * T)))


def thermal_bgr(T: float, soot: bool, v: float = 230.0) -> np.ndarray:
    """BGR uint8 of a thermal emitter at T (K) through the sensor above, exposed so that its
    brightest channel reads ``v`` (gamma 2.2): a blackbody (char, emissivity 0.9) or soot
    (emissivity ~ lambda^-1.25). Equal V: brightness cannot tell them apart."""
    spec = _planck(T) * ((_LAM / 550e-9) ** -1.25 if soot else 0.9)
    lin = (_FILTERS @ spec) / (_FILTERS @ _planck(6500.0))
    enc = 255.0 * ((lin / lin.max()) * (v / 255.0) ** 2.2) ** (1 / 2.2)
    return np.round(enc[::-1]).astype(np.uint8)


def _patch(bgr: np.ndarray) -> np.ndarray:
    crop = np.full((20, 20, 3), 30, np.uint8)
    crop[5:15, 5:15] = bgr
    return crop


def test_char_and_soot_flame_of_equal_brightness_differ_in_colour_temperature() -> None:
    """Char at 1000 K and a 1450 K soot flame, both V = 230 (unclipped): both pass the flame
    pixel rule (hue 10-35, V >= 200), but the char's hue is 11 (cool), the flame's 14 (hot)."""
    char, flame = thermal_bgr(1000.0, soot=False), thermal_bgr(1450.0, soot=True)
    hsv = [cv2.cvtColor(c[None, None], cv2.COLOR_BGR2HSV)[0, 0] for c in (char, flame)]
    assert [int(x[2]) for x in hsv] == [230, 230]
    assert [int(x[0]) for x in hsv] == [11, 14]
    fc, ff = colour_features(_patch(char)), colour_features(_patch(flame))
    assert fc["flame_area"] == ff["flame_area"] == 100
    assert fc["flame_hue"] == 11.0 and ff["flame_hue"] == 14.0
    p = PhaseParams()
    assert fc["flame_hue"] <= p.flame_hue_cool and ff["flame_hue"] >= p.flame_hue_hot


def test_warm_lit_smoke_is_not_flame_but_a_clipped_or_thermal_pixel_is() -> None:
    """Smoulder smoke or ash over a lit wall is warm-tinted but nearly grey (S ~ 45, hue 18,
    V 210; the plate look's glowing frames): no thermal emitter below ~2000 K is that blue
    (linear B/R > 0.3), so it is not flame unless its red channel is clipped."""
    crop = np.full((10, 30, 3), 30, np.uint8)
    crop[:, :10] = hsv_pixel(18, 45, 210)      # lit smoke: not flame
    crop[:, 10:20] = hsv_pixel(18, 150, 210)   # the same hue and V, thermal chroma: flame
    crop[:, 20:] = (200, 235, 255)             # R clipped, S 55: flame (colour unmeasurable)
    f = colour_features(crop)
    assert f["flame_area"] == 200
    assert colour_features(crop[:, :10])["flame_area"] == 0
    # The unclipped thermal pixels alone give the colour temperature.
    assert f["flame_hue"] == 18.0
    before = colour_features(crop, params=PhaseParams(flame_s_thermal=30.0))
    assert before["flame_area"] == 300


def _patch_rows(camera: str, crops: list[np.ndarray]) -> pd.DataFrame:
    rows = [colour_features(c) for c in crops]
    n = len(rows)
    return pd.DataFrame(rows).assign(camera=camera, frame=np.arange(n), time=np.arange(n) / FPS)


def test_char_coloured_bright_frames_are_glowing_or_uncertain_not_flaming() -> None:
    """2 s of a steady, bright patch (V 230, no flicker) after a 2 s dim glow: a 1450 K soot
    flame is flaming (score >= enter), 1000 K char glowing (score <= exit), and 1100 K char,
    between, stays in the hysteresis band (the label's bounds call it unclear) and is not
    entered as flaming."""
    p = PhaseParams()
    dim = _patch(hsv_pixel(5, 230, 120))
    out = {}
    for name, bgr in (("flame", thermal_bgr(1450.0, True)), ("char", thermal_bgr(1000.0, False)),
                      ("hot_char", thermal_bgr(1100.0, False))):
        ph = classify_phases(_patch_rows("top", [dim] * 60 + [_patch(bgr)] * 60), FPS)
        out[name] = ph
        assert (ph["phase"][:60] == "glowing").all()
    assert (out["flame"]["phase"][62:] == "flaming").all()
    assert out["flame"]["score_flaming"][70:].min() == pytest.approx(0.75)
    assert (out["char"]["phase"] != "flaming").all()
    assert out["char"]["score_flaming"][70:].max() == pytest.approx(0.375)
    hot = out["hot_char"]
    assert (hot["phase"] != "flaming").all()
    sf = hot["score_flaming"][70:]
    assert (sf >= p.exit).all() and (sf < p.enter).all()
    assert sf.iloc[0] == pytest.approx(0.75 * (0.5 + 0.5 / 3))


# ------------------------------------------------------------------------------ flicker

@pytest.mark.parametrize("freq", [6.0, 8.0, 10.0])
def test_flicker_strength_closed_form(freq: float) -> None:
    t = np.arange(300) / FPS
    mean, amp = 400.0, 80.0
    area = mean + amp * np.sin(2 * np.pi * freq * t + 0.3)
    rel = flicker_strength(area, FPS)
    # A sinusoid of amplitude A about m: RMS A / sqrt 2 relative to m.
    assert np.nanmedian(rel[30:-30]) == pytest.approx(amp / np.sqrt(2) / mean, rel=0.12)
    # Slow changes (tumbling at 1 Hz, a linear dimming) are not flicker.
    slow = mean + amp * np.sin(2 * np.pi * 1.0 * t) - 5 * t
    assert np.nanmax(flicker_strength(slow, FPS)) < 0.02
    # White noise of the same RMS hardly registers: the floor is subtracted.
    noise = mean + np.random.default_rng(1).normal(0, amp / np.sqrt(2), len(t))
    assert np.nanmedian(flicker_strength(noise, FPS)) < 0.05
    # Unknown stretches give NaN, a tiny area gives 0.
    gappy = area.copy()
    gappy[100:150] = np.nan
    assert np.isnan(flicker_strength(gappy, FPS)[125])
    assert flicker_strength(np.full(100, 1.0), FPS)[50] == 0.0


# ----------------------------------------------------------------------- hysteresis etc.

def _rows(camera: str, flame: np.ndarray, glow: np.ndarray) -> pd.DataFrame:
    n = len(flame)
    return pd.DataFrame({"camera": camera, "frame": np.arange(n), "time": np.arange(n) / FPS,
                         "flame_frac": flame, "glow_frac": glow,
                         "luminous_area": 100.0 * (flame + glow), "n_pixels": 400.0})


def test_hysteresis_ignores_short_glitches_and_keeps_reflaming() -> None:
    n = 600
    flame = np.zeros(n)
    glow = np.full(n, 0.2)
    flame[:150] = 0.3                 # flaming 0-5 s
    flame[40:43] = 0.0                # a 0.1 s dropout inside: bridged
    flame[300:302] = 0.3              # a 2-frame flash while glowing: ignored
    flame[360:420] = 0.3              # a 2 s re-flame: kept
    glow[500:] = 0.0                  # burnout from 16.7 s
    out = classify_phases(_rows("top", flame, glow), FPS)
    assert list(out.columns) == ["time", "phase", "score_flaming", "score_glowing",
                                 "score_burnout", "n_views"]
    ph = out["phase"].to_numpy()
    assert (ph[:150] == "flaming").all()
    assert (ph[150:360] == "glowing").all()
    assert (ph[360:420] == "flaming").all()
    assert (ph[420:500] == "glowing").all()
    assert (ph[500:] == "burnout").all()
    d = phase_durations(out, FPS)
    assert d["flaming"] == pytest.approx(7.0) and d["burnout"] == pytest.approx(100 / FPS)


def test_side_views_support_hidden_flame_and_stand_in_for_missing_top() -> None:
    n = 300
    top_f = np.zeros(n)
    side_f = np.zeros(n)
    side_f[:200] = 0.3                # flame underneath: only the side views see it
    glow = np.full(n, 0.2)
    top = _rows("top", top_f, glow)
    top.loc[250:, ["flame_frac", "glow_frac"]] = np.nan   # top view lost from 8.3 s
    side = _rows("front", side_f, glow)
    out = classify_phases(pd.concat([top, side]), FPS)
    assert (out["phase"][:200] == "flaming").all()
    assert (out["phase"][200:] == "glowing").all()
    assert out["n_views"][260] == 1 and out["n_views"][10] == 2
    # With the side views weighted to zero the top view alone decides.
    alone = classify_phases(pd.concat([top, side]), FPS, PhaseParams(side_weight=0.0))
    assert (alone["phase"][:240] == "glowing").all()


def test_phase_params_from_dict() -> None:
    p = PhaseParams.from_dict({"enter": 0.7, "exit_frames": 12, "flame_v_min": 190})
    assert p.enter == 0.7 and p.exit_frames == 12 and isinstance(p.exit_frames, int)
    with pytest.raises(InputError, match="unknown key 'entre'"):
        PhaseParams.from_dict({"entre": 0.7}, "exp.toml")
    with pytest.raises(InputError, match="exit must be below enter"):
        PhaseParams.from_dict({"enter": 0.3})
    with pytest.raises(InputError, match="integer"):
        PhaseParams.from_dict({"enter_frames": 2.5})
    with pytest.raises(InputError, match="must be a finite number"):
        PhaseParams.from_dict({"side_weight": "high"})


# ----------------------------------------------------------------- constructed flights

def flight_truth(rng: np.random.Generator) -> tuple[np.ndarray, list[float]]:
    """Phase label per frame: flaming -> glowing -> re-flame -> glowing -> burnout."""
    durations = [rng.uniform(4, 9), rng.uniform(5, 10), rng.uniform(1.5, 3),
                 rng.uniform(4, 8), rng.uniform(3, 6)]
    names = ["flaming", "glowing", "flaming", "glowing", "burnout"]
    edges = np.cumsum([0.0] + durations)
    t = np.arange(int(edges[-1] * FPS)) / FPS
    label = np.empty(len(t), object)
    for a, b, ph in zip(edges[:-1], edges[1:], names, strict=True):
        label[(t >= a) & (t < b)] = ph
    return label, list(edges[1:-1])


def render_crop(rng: np.random.Generator, phase: str, flame: float, glow_v: float,
                bg: np.ndarray, angle: float, view: str, size: int) -> np.ndarray:
    """A (size x size) BGR crop of the brand (an ellipse) in one phase.

    ``flame`` 0-1 scales the plume (flicker, dying flame), ``glow_v`` the char's brightness.
    """
    c = size // 2
    crop = np.clip(bg + rng.normal(0, 5, (size, size, 3)), 0, 255).astype(np.uint8)
    body = np.zeros((size, size), np.uint8)
    cv2.ellipse(body, (c, c + 2), (9, 5), angle, 0, 360, 1, -1)
    body = body.astype(bool)
    # Char: brownish while burning; burnt out it is dark grey (neutral: a brown body this dark
    # would pass for dim glow, as a dim glow is what it looks like pixel by pixel).
    crop[body] = (31, 32, 35) if phase == "burnout" else (28, 32, 45)
    if phase in ("glowing", "flaming") and glow_v > 0:
        # Red-orange char patches, dimming; a few hot specks (clipped) now and then.
        patches = body & (rng.random((size, size)) < rng.uniform(0.3, 0.5))
        crop[patches] = hsv_pixel(rng.uniform(0, 8), rng.uniform(190, 250), glow_v)
        specks = body & (rng.random((size, size)) < 0.02)
        crop[specks] = (240, 250, 255)
    if phase == "flaming" and flame > 0.05:
        plume = np.zeros((size, size), np.uint8)
        cy = c + 2 if view == "top" else c - 6            # rises towards the top camera
        sx, sy = (3 + 5 * flame, 3 + 5 * flame) if view == "top" else (3 + 6 * flame,
                                                                       3 + 10 * flame)
        cv2.ellipse(plume, (c, cy), (int(sx), int(sy)), 0, 0, 360, 1, -1)
        plume = plume.astype(bool) & (rng.random((size, size)) < 0.85)   # ragged edge
        core = np.zeros((size, size), np.uint8)
        cv2.ellipse(core, (c, cy), (int(sx / 2), int(sy / 2)), 0, 0, 360, 1, -1)
        crop[plume] = hsv_pixel(rng.uniform(14, 28), rng.uniform(100, 230),
                                rng.uniform(205, 255))
        crop[core.astype(bool)] = (235, 250, 255)
    crop = np.clip(crop.astype(np.int16) + rng.normal(0, 4, crop.shape), 0, 255)
    return crop.astype(np.uint8)


def flight_features(seed: int) -> tuple[pd.DataFrame, np.ndarray, list[float]]:
    """Per-camera features of a constructed flight, its true labels and transition times.

    Transitions are gradual as in a real burn: the flame dies out intermittently over its
    last second, the glow dims towards and through the 60-level threshold before burnout;
    the ROI size changes frame to frame (dynamic ROI), hot specks glint while glowing, and
    for 1.5-3 s the flame is underneath the brand, hidden from the top view.
    """
    rng = np.random.default_rng(seed)
    label, transitions = flight_truth(rng)
    n = len(label)
    t = np.arange(n) / FPS
    f1, f2 = rng.uniform(5, 11, 2)
    flick = (0.6 + 0.25 * np.sin(2 * np.pi * f1 * t + rng.uniform(0, 6))
             + 0.15 * np.sin(2 * np.pi * f2 * t + rng.uniform(0, 6)))
    flick = np.clip(flick + rng.normal(0, 0.1, n), 0, 1)
    # The flame weakens over the last second of each flaming segment, intermittently.
    flaming = label == "flaming"
    seg_end = np.full(n, np.inf)
    for a, b in _segments(flaming):
        seg_end[a:b] = b / FPS
    to_end = seg_end - t
    dying = np.clip(to_end / 1.0, 0, 1)
    flame = np.where(flaming, flick * np.where(rng.random(n) < 0.3 + 0.7 * dying, dying ** 0.5,
                                               0.0), 0.0)
    # Glow dims 190 -> 110 through the flight, then to ~40 over the last 1.5 s before burnout.
    glow_v = np.interp(t, [0, t[-1]], [190, 110])
    t_burn = transitions[-1]
    fade = np.clip((t_burn - t) / 1.5, 0, 1)
    glow_v = np.where(t < t_burn, 40 + (glow_v - 40) * fade, 0.0)
    hid0 = rng.uniform(0.5, max(0.6, transitions[0] - 3.5))
    hidden = (t >= hid0) & (t < hid0 + rng.uniform(1.5, 3.0))
    rows = []
    for view in ("top", "front", "left"):
        bg = rng.uniform(20, 140) * np.ones(3) + rng.uniform(-5, 5, 3)
        spin = rng.uniform(-40, 40)
        for k in range(n):
            if rng.random() < 0.05:                       # no detection in this view
                rows.append({"camera": view, "frame": k, "time": t[k]}
                            | {name: np.nan for name in FEATURE_NAMES})
                continue
            ph = label[k]
            if view == "top" and hidden[k] and ph == "flaming":
                ph = "glowing"                            # flame hidden from above
            size = int(rng.integers(32, 57))              # the detector's dynamic ROI
            crop = render_crop(rng, ph, flame[k], glow_v[k], bg, spin * t[k], view, size)
            rows.append({"camera": view, "frame": k, "time": t[k]} | colour_features(crop))
    return pd.DataFrame(rows), label, transitions


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    e = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(e == 1)[0], np.nonzero(e == -1)[0], strict=True))


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_constructed_flight_accuracy_and_durations(seed: int) -> None:
    features, label, transitions = flight_features(seed)
    out = classify_phases(features, FPS)
    assert len(out) == len(label)
    assert np.allclose(out["time"], np.arange(len(label)) / FPS)
    t = out["time"].to_numpy()
    far = np.min(np.abs(t[:, None] - np.asarray(transitions)[None, :]), axis=1) > 0.5
    acc = float(np.mean(out["phase"].to_numpy()[far] == label[far]))
    assert acc >= 0.90, acc
    pred = phase_durations(out, FPS)
    counts = pd.Series(label).value_counts()
    for ph in ("flaming", "glowing", "burnout"):
        assert abs(pred[ph] - counts[ph] / FPS) <= 1.0, (ph, pred, counts / FPS)
    # The re-flame is found as its own flaming segment: two flaming segments in all.
    seg = (out["phase"] != out["phase"].shift()).cumsum()
    phases = out.groupby(seg)["phase"].first().tolist()
    assert phases == ["flaming", "glowing", "flaming", "glowing", "burnout"]


def test_constructed_flight_needs_the_side_views() -> None:
    """Without side-view support the hidden-flame spell reads as glowing (why they matter)."""
    features, label, transitions = flight_features(2)
    top = features[features["camera"] == "top"]
    alone = classify_phases(top, FPS)
    both = classify_phases(features, FPS)
    first = label == "flaming"
    first[int(transitions[0] * FPS):] = False
    assert (both["phase"].to_numpy()[first] == "flaming").mean() > \
        (alone["phase"].to_numpy()[first] == "flaming").mean() + 0.1
