"""How the firebrand and the camera look in the twin's videos.

- **Body**: a slab (L x W x D along body x, y, z) whose visible faces are projected with the full
  camera model (edges densified, so lens distortion bends them as it would) and filled in a
  supersampled region of interest (ROI); its projected shape changes as it tumbles. A sphere
  (the non-burning reference) is drawn from its exact silhouette circle.
- **Combustion**: flaming = dark charring body under a bright yellow-orange plume that extends
  up, with the flow, and flickers (clipped core, orange edges); glowing = dark body with red-orange
  patches fixed on its faces, dimming with ``glow``; burnout = dark grey/black. Shed embers are
  small bright dots that streak with motion blur.
- **Ghosts**: reflections of the body and its flame in the side windows, drawn at the mirror
  images (:meth:`Tunnel.mirror`) where the camera's ray meets a window from inside, weighted by the
  Fresnel reflectance of that ray (:class:`~fbtrack.synth.scene.CameraScene`).
- **Camera**: motion blur (sub-frame renders averaged over the exposure), LED flicker (mains
  ripple averaged over the exposure plus a slow dimmer drift), lights-off frames, sensor noise from
  a pre-generated bank read at random offsets (cheap at full resolution).
- **The ``soot`` flame model** (a tuning appearance since its held-out report) draws everything
  of the brand itself (:class:`~fbtrack.synth.flames_soot.SootRenderer`: a ray-marched sooty
  flame and smoke column coloured by Planck's law, a torn bark flake with patchy glowing char,
  ember streaks, a rolling shutter and auto-exposure); :class:`BodyRenderer` hands it the frame.
- **The ``ribbon`` flame model** (a tuning appearance since its held-out report) likewise draws
  the whole brand (:class:`~fbtrack.synth.flames_ribbon.RibbonRenderer`: a twisted stringybark
  strip, laminar edge flames with a blue base, a travelling smouldering front, fibre sparks)
  and its own camera (:class:`~fbtrack.synth.flames_ribbon.RibbonSensor`: tone curve,
  vignetting, fixed-pattern noise, hot pixels; another x264 setting).
- **The ``quill`` flame model** (a tuning appearance since its held-out report) draws the whole
  brand too (:class:`~fbtrack.synth.flames_quill.QuillRenderer`: a curled bark quill, a
  wake-stabilised puffing flame, alligator-cracked glowing char, spinning char platelets, lens
  glare and sensor blooming) and its own camera (:class:`~fbtrack.synth.flames_quill.QuillSensor`:
  lateral chromatic aberration, Bayer mosaic and demosaic, white balance, gamma; another x264
  setting).
- **The ``lifted`` flame model** (a tuning appearance since its held-out report) draws the whole
  brand too (:class:`~fbtrack.synth.flames_lifted.LiftedRenderer`: a thick bark or wood chunk, a
  lifted, puffing, intermittently blown-off flame with a dim blue base, ash-coated glowing char
  that glows in its cracks and at its edges, ash flakes) and its own camera
  (:class:`~fbtrack.synth.flames_lifted.LiftedSensor`: depth of field, a filmic tone curve with
  highlight roll-off up to the full well, photon noise and row banding; another x264 setting).
- **The ``tuft`` flame model** (held out until its report; a tuning look since) draws the whole
  brand too (:class:`~fbtrack.synth.flames_tuft.TuftRenderer`: a porous clump of stringybark
  fibres, a flame spreading across it from the ignited end and trailing downstream from the
  burning band, burnt-through fibres glowing as thin lines, a smouldering front with grey-white
  smoke) and its own camera (:class:`~fbtrack.synth.flames_tuft.TuftSensor`: shake of the
  camera on the tunnel frame, a stepping auto-gain, a video knee; another x264 setting with
  2 s key-frame intervals).
- **The ``twig`` flame model** (HELD OUT: never run through the detector or the fit) draws the
  whole brand (:class:`~fbtrack.synth.flames_twig.TwigRenderer`: a charred, tapering eucalypt
  twig, pyrolysis jets from its char's cracks and a wake flame at its downstream end that blows
  off, cherry-red char with white-yellow cracks and an ash cap, grey-white smoke puffs, embers
  shed downstream) and its own camera (:class:`~fbtrack.synth.flames_twig.TwigSensor`: read and
  photon noise, motion-adaptive temporal noise reduction, unsharp-mask sharpening).
- **The ``plate`` flame model** (held out until its report; a tuning look since) draws the
  whole brand too (:class:`~fbtrack.synth.flames_plate.PlateRenderer`: a flat, cupped, furrowed
  plate of box or ironbark bark, laminar flame sheets along its edges joining into a narrow,
  partly detached wake flame with flame holes, glowing edges round dark, ash-skinned char,
  bluish then yellow-brown smoke, short-lived edge sparks) and its own camera
  (:class:`~fbtrack.synth.flames_plate.PlateSensor`: veiling glare, the LEDs' 100 Hz ripple
  as rolling-shutter bands, a green or magenta white-balance cast, read and column noise, and
  per-frame JPEG at 4:2:0 before the twin's writer).

Colours are 8-bit BGR; light is in units of 255 per unit albedo x irradiance.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import FACES, Tunnel
from fbtrack.synth.body_shapes import (
    bark_facets,
    chunk_points,
    plate_points,
    quill_points,
    strip_points,
    tuft_points,
    twig_points,
)
from fbtrack.synth.flames import FlameRandom, flame_emitters
from fbtrack.synth.flames_lifted import OUTPUT_NOISE_SHARE, LiftedRenderer, LiftedSensor
from fbtrack.synth.flames_plate import PLATE_CAMERA, PlateRenderer, PlateSensor
from fbtrack.synth.flames_quill import QuillRenderer, QuillSensor
from fbtrack.synth.flames_ribbon import RibbonRenderer, RibbonSensor
from fbtrack.synth.flames_soot import SootRenderer, flake_points
from fbtrack.synth.flames_tuft import TuftRenderer, TuftSensor
from fbtrack.synth.flames_twig import TWIG_CAMERA, TwigRenderer, TwigSensor
from fbtrack.synth.scene import CameraScene, led_irradiance

__all__ = [
    "APPEARANCES",
    "BODY_SHAPES",
    "FLAME_MODELS",
    "HELD_OUT_APPEARANCE",
    "PRESETS",
    "AppearanceSettings",
    "BodyRenderer",
    "NoiseBank",
    "appearance_for_preset",
    "in_interval",
    "led_gain",
    "parse_appearance",
    "quaternion_matrix",
]


#: Flame, smoke and spark models (see :mod:`fbtrack.synth.flames`; ``"soot"``:
#: :mod:`fbtrack.synth.flames_soot`; ``"ribbon"``: :mod:`fbtrack.synth.flames_ribbon`; ``"quill"``:
#: :mod:`fbtrack.synth.flames_quill`; ``"lifted"``: :mod:`fbtrack.synth.flames_lifted`; ``"tuft"``:
#: :mod:`fbtrack.synth.flames_tuft`; ``"plate"``: :mod:`fbtrack.synth.flames_plate`; ``"twig"``:
#: :mod:`fbtrack.synth.flames_twig`).
FLAME_MODELS = ("twin", "splat", "plume", "soot", "ribbon", "quill", "lifted", "tuft", "plate",
                "twig")
#: Shapes of the burning body (bounding box L x W x D); ``"flake"`` (a torn, bowed bark flake)
#: is drawn by the ``soot`` model only, ``"strip"`` (a long, twisted stringybark strip) by the
#: ``ribbon`` model only (and the ``ribbon`` model draws only it), ``"quill"`` (a partly rolled
#: hollow tube of bark) by the ``quill`` model only (and it draws only that), ``"chunk"`` (a thick,
#: rounded bark or wood chunk) by the ``lifted`` model only (and it draws only that), ``"tuft"`` (a
#: porous clump of stringybark fibres) by the ``tuft`` model only (and it draws only that),
#: ``"plate"`` (a flat, cupped, furrowed plate of box or ironbark bark) by the ``plate`` model
#: only (and it draws only that), ``"twig"`` (a charred, tapering wooden twig) by the ``twig``
#: model only (and it draws only that).
BODY_SHAPES = ("slab", "cylinder", "bark", "flake", "strip", "quill", "chunk", "tuft", "plate",
               "twig")


@dataclass(frozen=True)
class AppearanceSettings:
    """Strength of every visual effect of the twin (one set per preset).

    Attributes
    ----------
    noise_sigma: sensor noise, 1-sigma, DN (8-bit).
    noise_chroma: fraction (0..1) of the noise that is independent per channel.
    led_flicker_amplitude: relative amplitude of the LEDs' mains ripple.
    led_flicker_freq: ripple frequency, Hz (100 Hz: rectified 50 Hz mains; at 30 fps and a
        1/60 s exposure it aliases to a 10 Hz, 3-frame pattern of reduced amplitude).
    led_drift_amplitude, led_drift_freq: slow relative drift of the LED dimmer, -, Hz.
    exposure: exposure time, s (motion blur and flicker averaging).
    blur_samples: sub-frame renders averaged over the exposure.
    supersample: ROI supersampling factor for anti-aliased edges.
    ghost_gain: multiplies the windows' Fresnel reflectance (0 disables ghosts).
    flame_height: plume height at ``flame = 1``, m.
    flame_width: plume base width relative to the body's mean of L and W.
    flame_gain: flame brightness.
    flame_wobble: lateral wobble of the plume tip relative to its height.
    glow_gain: brightness of the glowing patches.
    glow_patches: number of glowing patches on the body.
    ember_gain: brightness of shed embers.
    body_albedo: RGB albedo of an inert, painted body (the reference sphere); ``None`` = bark.
    crf, encoder_preset: x264 quality and speed.
    gop_seconds: the encoder's key-frame interval, s (0: the writer's default, one per second).
    sensor_noise: noise (1-sigma DN at mid-grey) a look's own sensor adds before its codec (the
        ``plate`` camera's read, column and photon noise; its ``noise_sigma``, added after the
        camera by the twin, is then 0); 0 for the other looks.
    led_ripple: the LEDs' relative 100 Hz ripple as a rolling shutter sees it, row by row (the
        ``plate`` camera's bands; its ``led_flicker_amplitude``, a frame-wide gain, is then 0);
        0 for the other looks.
    jpeg_quality: per-frame JPEG quality (1-100, 4:2:0 chroma) of an MJPEG camera, encoded and
        decoded before the twin's writer (the ``plate`` camera); 0: none.
    tnr_strength, sharpen_amount: the ``twig`` camera's temporal noise reduction (the share,
        0..1, of its last output a still pixel keeps) and unsharp-mask sharpening amount; 0 for
        the other looks.
    flame_model: how flame, smoke and sparks look (:data:`FLAME_MODELS`): ``"twin"`` (the
        twin's own plume of circles), ``"splat"`` or ``"plume"`` (:mod:`fbtrack.synth.flames`),
        ``"soot"`` (:mod:`fbtrack.synth.flames_soot`, with its own camera effects), ``"ribbon"``
        (:mod:`fbtrack.synth.flames_ribbon`, with its own camera), ``"quill"``
        (:mod:`fbtrack.synth.flames_quill`, with its own lens and camera), ``"lifted"``
        (:mod:`fbtrack.synth.flames_lifted`, with its own lens and camera), ``"tuft"``
        (:mod:`fbtrack.synth.flames_tuft`, with its own camera), ``"plate"``
        (:mod:`fbtrack.synth.flames_plate`, with its own lens and camera).
    body_shape: the burning body's shape (:data:`BODY_SHAPES`): ``"slab"``, ``"cylinder"``,
        ``"bark"`` (a curled strip), ``"flake"`` (a torn, bowed flake; ``soot`` only) or
        ``"strip"`` (a twisted stringybark strip; ``ribbon`` only) or ``"quill"`` (a rolled
        bark tube; ``quill`` only) or ``"chunk"`` (a thick, rounded bark or wood chunk;
        ``lifted`` only) or ``"tuft"`` (a porous clump of stringybark fibres; ``tuft`` only) or
        ``"plate"`` (a flat, cupped, furrowed bark plate; ``plate`` only); the dims (L, W, D) are
        its bounding box. The reference sphere stays a
        sphere.
    """

    noise_sigma: float = 2.5
    noise_chroma: float = 0.5
    led_flicker_amplitude: float = 0.03
    led_flicker_freq: float = 100.0
    led_drift_amplitude: float = 0.02
    led_drift_freq: float = 0.13
    exposure: float = 1.0 / 60.0
    blur_samples: int = 6
    supersample: int = 4
    ghost_gain: float = 1.0
    flame_height: float = 0.12
    flame_width: float = 1.0
    flame_gain: float = 1.0
    flame_wobble: float = 0.2
    glow_gain: float = 1.0
    glow_patches: int = 10
    ember_gain: float = 1.0
    body_albedo: tuple[float, float, float] | None = None
    crf: int = 20
    encoder_preset: str = "veryfast"
    gop_seconds: float = 0.0
    sensor_noise: float = 0.0
    led_ripple: float = 0.0
    jpeg_quality: int = 0
    tnr_strength: float = 0.0
    sharpen_amount: float = 0.0
    flame_model: str = "twin"
    body_shape: str = "slab"

    def __post_init__(self) -> None:
        if self.flame_model not in FLAME_MODELS:
            raise InputError(f"unknown flame model {self.flame_model!r} "
                             f"(have {', '.join(FLAME_MODELS)})")
        if self.body_shape not in BODY_SHAPES:
            raise InputError(f"unknown body shape {self.body_shape!r} "
                             f"(have {', '.join(BODY_SHAPES)})")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, int | float) and not isinstance(value, bool) and value < 0:
                raise InputError(f"appearance setting {f.name} must be >= 0, got {value!r}")
        if self.body_shape == "flake" and self.flame_model != "soot":
            raise InputError("body shape 'flake' is drawn by the 'soot' flame model only, "
                             f"not {self.flame_model!r}")
        if (self.body_shape == "strip") != (self.flame_model == "ribbon"):
            raise InputError("the 'ribbon' flame model draws the body shape 'strip' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if (self.body_shape == "quill") != (self.flame_model == "quill"):
            raise InputError("the 'quill' flame model draws the body shape 'quill' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if (self.body_shape == "chunk") != (self.flame_model == "lifted"):
            raise InputError("the 'lifted' flame model draws the body shape 'chunk' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if (self.body_shape == "tuft") != (self.flame_model == "tuft"):
            raise InputError("the 'tuft' flame model draws the body shape 'tuft' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if (self.body_shape == "plate") != (self.flame_model == "plate"):
            raise InputError("the 'plate' flame model draws the body shape 'plate' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if (self.body_shape == "twig") != (self.flame_model == "twig"):
            raise InputError("the 'twig' flame model draws the body shape 'twig' only (and "
                             f"only it draws that), not {self.flame_model!r} on "
                             f"{self.body_shape!r}")
        if self.tnr_strength >= 1.0:
            raise InputError(f"appearance setting tnr_strength must be < 1, got "
                             f"{self.tnr_strength!r}")
        if self.jpeg_quality > 100:
            raise InputError(f"appearance setting jpeg_quality must be 0 (none) or 1-100, got "
                             f"{self.jpeg_quality!r}")
        if self.blur_samples < 1 or self.supersample < 1:
            raise InputError("appearance settings blur_samples and supersample must be >= 1")


PRESETS: dict[str, AppearanceSettings] = {
    "easy": AppearanceSettings(noise_sigma=1.0, led_flicker_amplitude=0.0,
                               led_drift_amplitude=0.0, ghost_gain=0.4, flame_height=0.08,
                               flame_wobble=0.1, ember_gain=0.5, blur_samples=4),
    "standard": AppearanceSettings(),
    "hard": AppearanceSettings(noise_sigma=5.0, led_flicker_amplitude=0.08,
                               led_drift_amplitude=0.05, ghost_gain=1.5, flame_height=0.18,
                               flame_width=1.3, flame_wobble=0.35, ember_gain=2.0, blur_samples=8,
                               crf=24),
    # A non-burning, painted sphere: the geometry and velocity reference.
    "reference": AppearanceSettings(body_albedo=(0.85, 0.83, 0.78), glow_patches=0),
}


#: Named appearance models: (flame model, body shape). Each is written from a physical
#: description of a burning brand (:mod:`fbtrack.synth.flames`, :mod:`~.flames_soot`,
#: :mod:`~.flames_ribbon`, :mod:`~.flames_quill`, :mod:`~.flames_lifted`, :mod:`~.flames_tuft`,
#: :mod:`~.flames_plate`), not from what the detector assumes. ``"plate"`` was held out until
#: its report (experiments/appearance_end_to_end/README.md, "Held-out report: plate", commit
#: d967dba) and is a tuning appearance since the fit changed after it. ``"tuft"`` was held
#: out until its report (same README, "Held-out report: tuft", commit 4015845) and
#: is a tuning appearance since the estimator changed after it. ``"lifted"`` was held out until
#: its report (experiments/appearance_end_to_end/README.md, "Held-out report: lifted") and is a
#: tuning appearance since the detector changed after it. ``"quill"`` was held out until its
#: report (experiments/appearance_end_to_end/README.md, "Held-out report: quill"), ``"ribbon"``
#: until it was reported on (2026-12-24, same README, "Held-out report: ribbon"), ``"soot"``
#: before it (same README, "Held-out report: soot"), and ``"plume"`` before that
#: (experiments/appearance_holdout); all four are now tuning appearances (SEEN).
APPEARANCES: dict[str, tuple[str, str]] = {
    "twin": ("twin", "slab"),          # the twin's own look (every figure before issue 12)
    "splat": ("splat", "slab"),        # a tall, bright, flickering flame body
    "splat-cylinder": ("splat", "cylinder"),
    "plume": ("plume", "bark"),        # tuning (was held out): whiter flame, grey smoke, sparks
    # Tuning (was held out; reported on): ray-marched sooty flame and dark smoke coloured by
    # Planck's law, torn bark flake with patchy glowing char and ash, ember streaks, rolling
    # shutter, auto-exposure.
    "soot": ("soot", "flake"),
    # Tuning (held out until its report in experiments/appearance_end_to_end/README.md,
    # "Held-out report: ribbon"): a twisted stringybark strip with laminar edge flames (blue
    # base, sooty yellow above, partial extinction), a smouldering front travelling along it,
    # ash, fibre sparks; another camera (tone curve, vignetting, fixed-pattern noise, hot
    # pixels, x264 setting).
    "ribbon": ("ribbon", "strip"),
    # Tuning (held out until its report in experiments/appearance_end_to_end/README.md,
    # "Held-out report: quill"): a curled bark quill (a partly rolled hollow tube) with a
    # wake-stabilised, puffing flame above it (side wrapping, lift-off, flashes),
    # alligator-cracked glowing char, spinning char platelets; its lens (glare, chromatic
    # aberration) and camera (blooming, Bayer mosaic and demosaic, white balance, gamma, x264
    # ultrafast).
    "quill": ("quill", "quill"),
    # Tuning (held out until its report in experiments/appearance_end_to_end/README.md,
    # "Held-out report: lifted"): a thick bark or wood chunk under a lifted, puffing flame
    # (stand-off 0.5-2 thicknesses, local blow-offs, a dim blue base), ash-coated glowing char
    # (lighter as the ash thickens, glowing in cracks and at edges), ash flakes; its lens
    # (depth of field) and camera (filmic tone curve up to the full well, photon noise, row
    # banding, x264 faster).
    "lifted": ("lifted", "chunk"),
    # Tuning (held out until its report, "Held-out report: tuft"): a porous clump of
    # stringybark fibres lit at one end, its flame spreading across
    # the fibres in 1-3 s and trailing downstream from the burning band (off the centre of mass,
    # turning with the tuft; partial extinction), burnt-through fibres glowing as thin lines, a
    # smouldering front with grey-white smoke; its camera (shake on the tunnel frame, a
    # stepping auto-gain, a video knee, x264 fast with 2 s key-frame intervals).
    "tuft": ("tuft", "tuft"),
    # Tuning (held out until its report, "Held-out report: plate"): a flat, cupped plate of
    # box / ironbark bark, furrowed on its outer face, burning from its edges: laminar edge
    # sheets (blue base) joining into a narrow, partly detached wake flame whose tip flickers
    # at 8-15 Hz, flame holes, glowing edges round dark ash-skinned char, bluish then
    # yellow-brown smoke, short-lived edge sparks; an MJPEG camera (veiling glare, 100 Hz
    # rolling-shutter bands, a green / magenta tint, read and column noise, JPEG 4:2:0).
    "plate": ("plate", "plate"),
    # HELD OUT (never run through the detector, tracker or fit): a charred, tapering eucalypt
    # twig tumbling; intermittent pyrolysis jets from its char's cracks and a wake flame
    # anchored at its downstream end that blows off now and then; cherry-red char with
    # white-yellow crack lines and an ash-grey cap at its thin end; dense grey-white smoke
    # puffs; embers shed downstream; a camera whose image processor denoises in time (trails)
    # and sharpens (halos), x264 medium with 0.5 s key-frame intervals.
    "twig": ("twig", "twig"),
}
#: The look kept out of all tuning, or None where every look has been seen. None: ``plate``,
#: written after ``tuft``'s report from physical descriptions only, was held out until its
#: report (experiments/appearance_end_to_end/README.md, "Held-out report: plate", commit
#: d967dba: run once); the fit changed on seeing it (a camera whose detections spread about the
#: path by 5x the centre sd its detector states is named and widens the positions,
#: ``fitting.off_path_cameras``), so it is a tuning look now, as ``tuft`` is. A new look,
#: written from physical descriptions and never run through the detector or the fit, is needed
#: before the next held-out report. That look is ``twig`` (fbtrack/synth/flames_twig.py), written
#: after ``plate``'s report from physical descriptions only: HELD OUT until its report.
HELD_OUT_APPEARANCE: str | None = "twig"


def parse_appearance(name: str) -> tuple[str, str]:
    """(flame model, body shape) of an appearance name: one of :data:`APPEARANCES`, or
    ``FLAME/BODY`` (e.g. ``"splat/bark"``, ``"twin/cylinder"``)."""
    name = str(name)
    if name in APPEARANCES:
        return APPEARANCES[name]
    flame, _, body = name.partition("/")
    if flame in APPEARANCES:
        flame, default_body = APPEARANCES[flame]
    elif flame in FLAME_MODELS:
        default_body = "slab"
    else:
        default_body = ""
    body = body or default_body
    if body == "flake" and flame != "soot":
        raise InputError(f"appearance {name!r}: the flake body is drawn by the soot flame only")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "strip") != (flame == "ribbon"):
        raise InputError(f"appearance {name!r}: the ribbon flame is drawn on the strip body only "
                         "(and the strip by the ribbon flame only)")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "quill") != (flame == "quill"):
        raise InputError(f"appearance {name!r}: the quill flame is drawn on the quill body only "
                         "(and the quill body by the quill flame only)")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "chunk") != (flame == "lifted"):
        raise InputError(f"appearance {name!r}: the lifted flame is drawn on the chunk body only "
                         "(and the chunk body by the lifted flame only)")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "tuft") != (flame == "tuft"):
        raise InputError(f"appearance {name!r}: the tuft flame is drawn on the tuft body only "
                         "(and the tuft body by the tuft flame only)")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "plate") != (flame == "plate"):
        raise InputError(f"appearance {name!r}: the plate flame is drawn on the plate body only "
                         "(and the plate body by the plate flame only)")
    if flame in FLAME_MODELS and body in BODY_SHAPES and (body == "twig") != (flame == "twig"):
        raise InputError(f"appearance {name!r}: the twig flame is drawn on the twig body only "
                         "(and the twig body by the twig flame only)")
    if flame not in FLAME_MODELS or body not in BODY_SHAPES:
        raise InputError(f"unknown appearance {name!r}: choose one of {', '.join(APPEARANCES)} "
                         f"or FLAME/BODY with FLAME in {', '.join(FLAME_MODELS)} and BODY in "
                         f"{', '.join(BODY_SHAPES)}")
    return flame, body


def appearance_for_preset(preset: str, appearance: str = "twin") -> AppearanceSettings:
    """The appearance settings of a preset (``easy``, ``standard``, ``hard`` or ``reference``)
    with the flame model and body shape of ``appearance`` (:func:`parse_appearance`; the
    reference sphere keeps its painted, non-burning look whatever the appearance)."""
    try:
        base = PRESETS[preset]
    except KeyError:
        raise InputError(f"unknown preset {preset!r} (have {sorted(PRESETS)})") from None
    flame, body = parse_appearance(appearance)
    if base.body_albedo is not None or (flame, body) == ("twin", "slab"):
        return base
    if flame == "soot":
        # Its camera records at a lower x264 quality (more compression around the flame).
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 6)
    if flame == "ribbon":
        # Its camera's encoder: a faster x264 preset (fewer coding tools: blockier) at a
        # slightly lower quality.
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 3,
                       encoder_preset="superfast")
    if flame == "quill":
        # Its recorder: x264's fastest preset (no deblocking filter, no CABAC: blockier) at a
        # slightly lower quality.
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 2,
                       encoder_preset="ultrafast")
    if flame == "lifted":
        # Its recorder: x264 ``faster`` at a lower quality; most of its noise is the sensor's
        # (photon, read, row banding: LiftedSensor), the rest is added after the tone curve.
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 4,
                       encoder_preset="faster",
                       noise_sigma=OUTPUT_NOISE_SHARE * base.noise_sigma)
    if flame == "tuft":
        # Its recorder: x264 ``fast`` (a slower preset than any other look's) at a lower quality,
        # with a key frame every 2 s (every other look: 1 s).
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 5,
                       encoder_preset="fast", gop_seconds=2.0)
    if flame == "plate":
        # Its camera: MJPEG (per-frame JPEG, 4:2:0, at the preset's quality) with its own read
        # and column noise before it, and the LEDs' ripple as rolling-shutter bands instead of a
        # frame-wide flicker; the twin's writer then stores the decoded frames nearly losslessly
        # (x264 ultrafast at a CRF 6 below the others'), so the JPEG's artefacts are what remain.
        quality, ripple = PLATE_CAMERA[preset]
        return replace(base, flame_model=flame, body_shape=body, crf=max(base.crf - 6, 0),
                       encoder_preset="ultrafast", noise_sigma=0.0, sensor_noise=base.noise_sigma,
                       led_flicker_amplitude=0.0, led_ripple=ripple, jpeg_quality=quality)
    if flame == "twig":
        # Its camera: its own read and photon noise before its image processor's temporal
        # noise reduction and sharpening (TwigSensor); its recorder x264 ``medium`` at a CRF 1
        # above the others' with a key frame every 0.5 s (I / P quality pulsing).
        tnr, sharpen = TWIG_CAMERA[preset]
        return replace(base, flame_model=flame, body_shape=body, crf=base.crf + 1,
                       encoder_preset="medium", gop_seconds=0.5, noise_sigma=0.0,
                       sensor_noise=base.noise_sigma, tnr_strength=tnr, sharpen_amount=sharpen)
    return replace(base, flame_model=flame, body_shape=body)


# ---------------------------------------------------------------------------------------------
# Lighting and noise
# ---------------------------------------------------------------------------------------------
def led_gain(times: np.ndarray, settings: AppearanceSettings,
             lights_off: tuple[float, float] | None, seed: int = 0,
             fps: float = 30.0) -> np.ndarray:
    """LED brightness (N,) seen by frames exposed at ``times`` (N,) s (exposure centres).

    Frames are whole: the switch-off and switch-on fall on frame boundaries, so the frame exposed
    at ``lights_off[0]`` is the first dark one and the frame exposed at ``lights_off[1]`` the first
    lit one (decided half a frame early, so rounding of the times cannot move them). The mains
    ripple is averaged over the exposure (its amplitude times ``sinc(f * exposure)``).
    """
    t = np.asarray(times, float)
    rng = np.random.default_rng(seed + 101)
    phi, psi = rng.uniform(0, 2 * np.pi, 2)
    s = settings
    ripple = s.led_flicker_amplitude * np.sinc(s.led_flicker_freq * s.exposure) * np.cos(
        2 * np.pi * s.led_flicker_freq * t + phi)
    drift = s.led_drift_amplitude * np.sin(2 * np.pi * s.led_drift_freq * t + psi)
    gain = 1.0 + ripple + drift
    if lights_off is not None:
        gain = np.where(in_interval(t, lights_off, fps), 0.0, gain)
    return gain


def in_interval(times: np.ndarray, interval: tuple[float, float], fps: float) -> np.ndarray:
    """Whether frames exposed at ``times`` (N,) lie in ``[interval[0], interval[1])`` with the
    edges moved half a frame early (whole frames, robust to rounding of frame times)."""
    t = np.asarray(times, float)
    half = 0.5 / fps
    return (t >= interval[0] - half) & (t < interval[1] - half)


class NoiseBank:
    """Sensor noise for frames (H, W, 3): a bank of Gaussian noise read at random offsets.

    The bank holds the positive and negative parts as ``uint8`` so that adding noise is two
    saturating OpenCV operations (no float conversion of the whole frame).
    """

    def __init__(self, size: tuple[int, int], sigma: float, chroma: float = 0.5,
                 seed: int = 0, pad: int = 61) -> None:
        w, h = size
        self.size, self.sigma, self.pad = (w, h), float(sigma), pad
        self.rng = np.random.default_rng(seed + 31337)
        if sigma <= 0:
            self.pos = self.neg = None
            return
        rows, cols = h + pad, w + pad
        self.pos = np.empty((rows, cols, 3), np.uint8)
        self.neg = np.empty((rows, cols, 3), np.uint8)
        # In blocks of rows: the float temporaries stay small at full resolution.
        for r0 in range(0, rows, 128):
            n = min(128, rows - r0)
            common = self.rng.standard_normal((n, cols, 1), dtype=np.float32)
            own = self.rng.standard_normal((n, cols, 3), dtype=np.float32)
            noise = np.rint(sigma * (np.sqrt(1 - chroma**2) * common + chroma * own))
            self.pos[r0:r0 + n] = np.clip(noise, 0, 255)
            self.neg[r0:r0 + n] = np.clip(-noise, 0, 255)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Add noise to ``frame`` (H, W, 3) uint8 in place (and return it)."""
        import cv2

        if self.pos is None:
            return frame
        w, h = self.size
        # One offset for both parts: together they are the bank's Gaussian noise at that offset.
        dy, dx = self.rng.integers(0, self.pad + 1, 2)
        cv2.add(frame, self.pos[dy:dy + h, dx:dx + w], dst=frame)
        cv2.subtract(frame, self.neg[dy:dy + h, dx:dx + w], dst=frame)
        return frame


# ---------------------------------------------------------------------------------------------
# Body geometry
# ---------------------------------------------------------------------------------------------
def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) body -> tunnel of unit quaternions (N, 4) (w, x, y, z)."""
    q = np.atleast_2d(np.asarray(q, float))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


# Face k of the unit cube: (axis, sign) of its normal and its 4 corners (counter-clockwise).
_FACE_AXES = [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)]


def _unit_faces() -> np.ndarray:
    faces = []
    for axis, sign in _FACE_AXES:
        a, b = [i for i in range(3) if i != axis]
        quad = []
        for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            c = np.zeros(3)
            c[axis], c[a], c[b] = sign, sa, sb
            quad.append(c)
        faces.append(quad)
    return 0.5 * np.array(faces)          # (6, 4, 3), half-extents of a unit cube


_UNIT_FACES = _unit_faces()
_EDGE_T = np.linspace(0.0, 1.0, 5)[:-1]   # densify edges: lens distortion bends them


def _densify(quads: np.ndarray) -> np.ndarray:
    """Points (..., 16, 3) along the edges of quads (..., 4, 3)."""
    nxt = np.roll(quads, -1, axis=-2)
    pts = quads[..., :, None, :] + _EDGE_T[:, None] * (nxt - quads)[..., :, None, :]
    return pts.reshape(*quads.shape[:-2], 4 * len(_EDGE_T), 3)


def slab_corners(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Face corner points (6, 4, 3) in the tunnel frame of a slab at ``position`` (3,)."""
    return position + (_UNIT_FACES * dims) @ R.T


def cylinder_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray,
                    n: int = 16) -> np.ndarray:
    """Points (2 n, 3) of the two end circles of a cylinder along body x (length ``dims[0]``,
    diameter the mean of ``dims[1]`` and ``dims[2]``) centred at ``position`` (3,): the convex
    hull of their projections is its silhouette (a cylinder is convex)."""
    r = 0.25 * float(dims[1] + dims[2])
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.zeros(n), r * np.cos(ang), r * np.sin(ang)], axis=1)
    ends = np.concatenate([ring + [0.5 * dims[0], 0, 0], ring - [0.5 * dims[0], 0, 0]])
    return position + ends @ R.T


def silhouette_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray, shape: str,
                      camera_centre: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) whose projections' convex hull is the body's silhouette (for the
    curled bark strip: its convex hull, which is what a box around it measures)."""
    if shape == "sphere":
        return _sphere_rim(position, 0.5 * float(np.max(dims)), camera_centre)
    if shape == "cylinder":
        return cylinder_points(position, R, dims)
    if shape == "flake":
        return flake_points(position, R, dims)
    if shape == "strip":
        return strip_points(position, R, dims)
    if shape == "quill":
        return quill_points(position, R, dims)
    if shape == "chunk":
        return chunk_points(position, R, dims)
    if shape == "tuft":
        return tuft_points(position, R, dims)
    if shape == "plate":
        return plate_points(position, R, dims)
    if shape == "twig":
        return twig_points(position, R, dims)
    if shape == "bark":
        c, rots, fd = bark_facets(dims)
        return np.concatenate([_densify(slab_corners(position + R @ c[j], R @ rots[j], fd))
                               .reshape(-1, 3) for j in range(len(c))])
    return _densify(slab_corners(position, R, dims)).reshape(-1, 3)


def _sphere_rim(centre: np.ndarray, radius: float, eye: np.ndarray, n: int = 40) -> np.ndarray:
    """Points (n, 3) of the circle where the viewing cone from ``eye`` touches a sphere."""
    v = centre - eye
    dist = float(np.linalg.norm(v))
    v = v / dist
    r = min(radius, 0.999 * dist)
    c = centre - v * r * r / dist
    rho = r * np.sqrt(1 - (r / dist) ** 2)
    a = np.cross(v, [0.0, 0.0, 1.0] if abs(v[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(v, a)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return c + rho * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)


# ---------------------------------------------------------------------------------------------
# The ROI renderer
# ---------------------------------------------------------------------------------------------
@dataclass
class _Layer:
    """What one sub-frame contributes: opaque polygons and emitting circles, in pixels."""

    polys: list[tuple[np.ndarray, np.ndarray]]        # (points (K, 2), albedo-lit RGB (3,))
    spots: list[tuple[np.ndarray, float, np.ndarray]]  # (centre (2,), radius px, RGB (3,))
    flame: list[tuple[np.ndarray, float, float]]       # (centre (2,), radius px, intensity)
    # Gaussian puffs (flame models other than the twin's): (centre (2,), flow direction (2,)
    # unit, sigma along, sigma across px, BGR light or smoke colour (3,), smoke opacity or 0).
    puffs: list[tuple[np.ndarray, np.ndarray, float, float, np.ndarray, float]] = field(
        default_factory=list)


def _bbox(layers: list[_Layer]) -> tuple[float, float, float, float] | None:
    """Pixel box (x0, y0, x1, y1) of everything the layers draw (glows with a 2.5 r margin)."""
    xs, ys = [], []
    for layer in layers:
        for pts, _ in layer.polys:
            xs += [pts[:, 0].min(), pts[:, 0].max()]
            ys += [pts[:, 1].min(), pts[:, 1].max()]
        for c, r, *_ in layer.spots + layer.flame:
            if c is not None:
                xs += [c[0] - 2.5 * r, c[0] + 2.5 * r]
                ys += [c[1] - 2.5 * r, c[1] + 2.5 * r]
        for c, _, sa, sc, *_ in layer.puffs:
            r = 3.0 * max(sa, sc)
            xs += [c[0] - r, c[0] + r]
            ys += [c[1] - r, c[1] + r]
    if not xs:
        return None
    return min(xs), min(ys), max(xs), max(ys)


def _inset(hull: np.ndarray, delta: float) -> np.ndarray:
    """Convex polygon (K, 2) moved inwards by ``delta`` along every edge normal.

    OpenCV's polygon fill includes every pixel its edges touch, which grows a polygon by about
    half a pixel all round; insetting by that much makes the supersampled coverage unbiased
    (the filled area equals the polygon's area; tested).
    """
    p = hull.astype(float)
    if len(p) < 3:
        return p
    nxt = np.concatenate([p[1:], p[:1]])
    e = nxt - p                                           # edge i: p[i] -> p[i + 1]
    area2 = float(np.sum(p[:, 0] * nxt[:, 1] - nxt[:, 0] * p[:, 1]))
    if abs(area2) < 1e-9:
        return p
    length = np.maximum(np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2), 1e-12)[:, None]
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / length    # a normal of each edge
    if area2 > 0:
        n = -n                                            # make it point inwards
    n_prev = np.concatenate([n[-1:], n[:-1]])             # edge i - 1 ends at p[i]
    denom = 1.0 + np.sum(n * n_prev, axis=1, keepdims=True)
    shift = delta * (n + n_prev) / np.maximum(denom, 0.2)  # clamp at very sharp corners
    return p + shift


def _flame_rgb(intensity: np.ndarray) -> np.ndarray:
    """Flame light (..., 3) BGR of intensity (...): orange edges, clipped yellow-white core."""
    return intensity[..., None] * np.array([0.45, 1.25, 2.3], np.float32) * 255.0


def composite_layers(frame: np.ndarray, layers: list[_Layer], mask: np.ndarray,
                     weight: np.ndarray | None, gain: float, ss: int, flame_sigma: float) -> None:
    """Render sub-frame layers in a supersampled ROI and composite their mean onto ``frame``.

    ``mask`` (H, W) bool limits where the light reaches the camera (the aperture, or a window
    for ghosts); ``gain`` times ``weight`` (H, W) (``None``: 1) scales the whole contribution
    (reflectance for ghosts: ``out = out * (1 - w a) + w (C + E)``). Polygons are opaque
    (coverage ``a``, colour ``C``); spots (glow patches, on the body only) and the flame emit
    (``E``). ``ss`` is the largest supersampling factor (smaller for large ROIs, whose edges
    need less of it); ``flame_sigma`` px softens the flame.
    """
    import cv2

    box = _bbox(layers)
    if box is None:
        return
    h, w = frame.shape[:2]
    pad = int(np.ceil(3 * flame_sigma)) + 2
    x0, y0 = max(0, int(np.floor(box[0])) - pad), max(0, int(np.floor(box[1])) - pad)
    x1, y1 = min(w, int(np.ceil(box[2])) + pad + 1), min(h, int(np.ceil(box[3])) + pad + 1)
    if x1 <= x0 or y1 <= y0:
        return
    m = mask[y0:y1, x0:x1]
    if not np.any(m):
        return
    rw, rh = x1 - x0, y1 - y0
    ss = int(max(2, min(ss, 160 // max(rw, rh, 1))))
    W, H = rw * ss, rh * ss
    has_spots = any(layer.spots for layer in layers)
    has_flame = any(layer.flame for layer in layers)
    alpha = np.zeros((H, W), np.float32)
    colour = np.zeros((H, W, 3), np.float32)
    # Per-layer scratch canvases: only the part a layer touches is cleared and used.
    a_i = np.empty((H, W), np.float32)
    c_i = np.empty((H, W, 3), np.float32)
    if has_spots:
        spots = np.zeros((H, W, 3), np.float32)
        s_i = np.empty((H, W, 3), np.float32)
    if has_flame:
        flame = np.zeros((H, W), np.float32)
        f_i = np.empty((H, W), np.float32)
    shift = 4
    one = 1 << shift
    scale = ss * one
    # Pixel (u, v) covers [u - 0.5, u + 0.5]; supersampled pixel j covers [j, j + 1] / ss of the
    # ROI that starts at x0 - 0.5. Coordinates are fixed-point with ``shift`` fractional bits.
    off = np.array([x0 - 0.5, y0 - 0.5])

    def fixed(pts: np.ndarray) -> np.ndarray:
        return np.rint((pts - off) * scale - 0.5 * one).astype(np.int32)

    def sub_box(pts: np.ndarray, margin: float) -> tuple[slice, slice, np.ndarray]:
        """Rows, cols of the canvas the fixed-point points touch, and the points' shift."""
        lo = np.floor(pts.min(axis=0) / one - margin).astype(int)
        hi = np.ceil(pts.max(axis=0) / one + margin).astype(int) + 1
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [W, H])
        return slice(lo[1], hi[1]), slice(lo[0], hi[0]), lo * one

    any_spots = any_flame = False
    for layer in layers:
        if layer.polys:
            fixed_polys = [np.rint(_inset(cv2.convexHull(fixed(pts)).reshape(-1, 2), 0.5 * one))
                           .astype(np.int32) for pts, _ in layer.polys]
            rows, cols, o = sub_box(np.concatenate(fixed_polys), 1)
            if rows.stop > rows.start and cols.stop > cols.start:
                a_v, c_v = a_i[rows, cols], c_i[rows, cols]
                a_v.fill(0)
                c_v.fill(0)
                for hull, (_, rgb) in zip(fixed_polys, layer.polys, strict=True):
                    hull = (hull - o).astype(np.int32)
                    cv2.fillConvexPoly(a_v, hull, 1.0, cv2.LINE_8, shift)
                    cv2.fillConvexPoly(c_v, hull, tuple(float(x) for x in rgb), cv2.LINE_8,
                                       shift)
                alpha[rows, cols] += a_v
                colour[rows, cols] += c_v
                if layer.spots:
                    any_spots = True
                    s_v = s_i[rows, cols]
                    s_v.fill(0)
                    for c, r, rgb in layer.spots:
                        col = tuple(float(x) for x in rgb)
                        if c is None:          # glow of the whole visible surface
                            s_v += np.asarray(col, np.float32)
                            continue
                        cc = fixed(c[None])[0] - o
                        cv2.circle(s_v, (int(cc[0]), int(cc[1])), max(1, int(r * scale)), col,
                                   -1, cv2.LINE_8, shift)
                    # Glowing patches lie on the body's surface.
                    spots[rows, cols] += s_v * a_v[:, :, None]
        if layer.flame:
            any_flame = True
            cen = fixed(np.array([c for c, _, _ in layer.flame]))
            rad = np.array([max(1, int(r * scale)) for _, r, _ in layer.flame])
            rows, cols, o = sub_box(np.concatenate([cen - rad[:, None], cen + rad[:, None]]), 1)
            if rows.stop > rows.start and cols.stop > cols.start:
                f_v = f_i[rows, cols]
                f_v.fill(0)
                # Tip (dimmer) circles come first, so the bright base overwrites them.
                for cc, r, (_, _, inten) in zip(cen - o, rad, layer.flame, strict=True):
                    cv2.circle(f_v, (int(cc[0]), int(cc[1])), int(r), float(inten), -1,
                               cv2.LINE_8, shift)
                flame[rows, cols] += f_v
    n = float(len(layers))
    inter = cv2.INTER_AREA
    a = cv2.resize(alpha, (rw, rh), interpolation=inter) / n
    c = cv2.resize(colour, (rw, rh), interpolation=inter) / n
    e = np.zeros((rh, rw, 3), np.float32)
    if any_spots:
        sp = cv2.resize(spots, (rw, rh), interpolation=inter) / n
        e += cv2.GaussianBlur(sp, (0, 0), 0.6)
    if any_flame:
        fl = cv2.resize(flame, (rw, rh), interpolation=inter) / n
        e += _flame_rgb(cv2.GaussianBlur(fl, (0, 0), max(0.5, flame_sigma)))
    mw = m.astype(np.float32) * np.float32(gain)
    if weight is not None:
        mw *= weight[y0:y1, x0:x1]
    roi = frame[y0:y1, x0:x1].astype(np.float32)
    aw = (a * mw)[:, :, None]
    out = roi * (1.0 - aw) + (c + e) * mw[:, :, None]
    if any(layer.puffs for layer in layers):
        light, smoke, smoke_rgb = _puff_fields(layers, x0, y0, rw, rh)
        sw = (smoke * mw)[:, :, None]
        out = out * (1.0 - sw) + smoke_rgb * sw
        # An envelope flame wraps the body: the opaque body hides the half of it behind.
        out += light * ((1.0 - 0.5 * a) * mw)[:, :, None]
    frame[y0:y1, x0:x1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _puff_fields(layers: list[_Layer], x0: int, y0: int, rw: int, rh: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The puffs of sub-frame ``layers`` on the ROI (rh, rw) at (x0, y0): emitted light
    (rh, rw, 3) BGR, smoke opacity (rh, rw) and the smoke's colour (3,) BGR, each the mean over
    the sub-frames (motion blur). Smoke puffs of one sub-frame combine as ``1 - prod(1 - o)``."""
    light = np.zeros((rh, rw, 3), np.float32)
    smoke = np.zeros((rh, rw), np.float32)
    smoke_rgb = np.zeros(3, np.float32)
    for layer in layers:
        transmit = np.ones((rh, rw), np.float32) if any(p[5] > 0 for p in layer.puffs) else None
        for c, ax, sa, sc, rgb, op in layer.puffs:
            r = 3.0 * max(sa, sc)
            i0, i1 = max(int(np.floor(c[1] - r)) - y0, 0), min(int(np.ceil(c[1] + r)) - y0 + 1, rh)
            j0, j1 = max(int(np.floor(c[0] - r)) - x0, 0), min(int(np.ceil(c[0] + r)) - x0 + 1, rw)
            if i1 <= i0 or j1 <= j0:
                continue
            dy = (np.arange(i0, i1, dtype=np.float32) + y0 - c[1])[:, None]
            dx = (np.arange(j0, j1, dtype=np.float32) + x0 - c[0])[None, :]
            along = (dx * ax[0] + dy * ax[1]) / sa
            across = (dy * ax[0] - dx * ax[1]) / sc
            g = np.exp(-0.5 * (along * along + across * across)).astype(np.float32)
            if op > 0:
                transmit[i0:i1, j0:j1] *= 1.0 - np.float32(min(op, 1.0)) * g
                smoke_rgb = np.asarray(rgb, np.float32)
            else:
                light[i0:i1, j0:j1] += g[:, :, None] * np.asarray(rgb, np.float32)
        if transmit is not None:
            smoke += 1.0 - transmit
    n = float(len(layers))
    return light / n, smoke / n, smoke_rgb


# ---------------------------------------------------------------------------------------------
# The body renderer
# ---------------------------------------------------------------------------------------------
_ALBEDO = {
    "flaming": np.array([0.16, 0.11, 0.07]),     # charring bark (RGB)
    "glowing": np.array([0.09, 0.08, 0.075]),    # char
    "burnout": np.array([0.10, 0.10, 0.10]),     # ash-grey, nearly black
}
_GLOW_RGB = np.array([1.0, 0.2, 0.05]) * 0.9 * 255.0   # red-orange char glow (RGB)
_SMOKE_LIGHT = np.ones(3) * 255.0                      # smoke albedo x this x irradiance


def glow_level(state: dict, settings: AppearanceSettings) -> float:
    """The glow strength (0..1, times the preset's gain) of a body state."""
    return float(state.get("glow", 0.0)) * settings.glow_gain
# Embers are incandescent: far brighter per area than the lit walls, so that even a sub-pixel
# ember saturates part of its pixel (radiance 2.5 x the 8-bit white level).
_EMBER_RGB = np.array([1.0, 0.55, 0.12]) * 255.0 * 2.5


class BodyRenderer:
    """Draws the firebrand (body, glow, flame, ghosts) and its embers into frames of one camera.

    The random details (glow patch layout, flame wobble phases) are fixed by ``seed`` and attached
    to the body frame, so they move with the body.
    """

    def __init__(self, camera: Camera, tunnel: Tunnel, scene: CameraScene,
                 settings: AppearanceSettings, shape: str = "slab", seed: int = 0) -> None:
        if shape not in ("slab", "sphere") + BODY_SHAPES:
            raise InputError(f"unknown body shape {shape!r} (sphere or one of "
                             f"{', '.join(BODY_SHAPES)})")
        # A burning sample (the flight's slab) takes the appearance's body shape.
        if shape == "slab":
            shape = settings.body_shape
        self.camera, self.tunnel, self.scene, self.s, self.shape = (
            camera, tunnel, scene, settings, shape)
        self.flame_random = FlameRandom.from_seed(seed)
        self.eye = camera.centre
        self.f_px = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
        # Each camera has its own sensor, but the body is the same object: the layout depends on
        # the seed only, not on the camera.
        rng = np.random.default_rng(seed + 4242)
        k = settings.glow_patches
        self.patch_face = rng.integers(0, 6, k)
        self.patch_uv = rng.uniform(-0.4, 0.4, (k, 2))
        self.patch_size = rng.uniform(0.12, 0.3, k)
        self.patch_strength = rng.uniform(0.5, 1.0, k)
        self.patch_phase = rng.uniform(0, 2 * np.pi, k)
        self.patch_freq = rng.uniform(0.15, 0.6, k)
        self.wobble_freq = rng.uniform(5.0, 11.0, (2, 3))
        self.wobble_phase = rng.uniform(0, 2 * np.pi, (2, 3))
        self.led_segments = [(np.asarray(led.get("corner", (1, 1)), float),
                              np.asarray(led.get("z_range", (0.0, 2.0)), float))
                             for led in tunnel.leds]
        # Side windows that can show reflections in this camera, with the pixels where they do.
        self.mirrors = {}
        self.window_masks = {}
        for face in tunnel.window_faces:
            k = FACES.index(face)
            win = scene.window_face == k
            if win.any():
                n, d = tunnel.face_plane(face)
                self.mirrors[face] = (n, d, k)
                self.window_masks[face] = win
        # The soot model draws the whole brand (and the exposure) itself.
        self.soot = (SootRenderer(self, settings, shape, seed)
                     if settings.flame_model == "soot" and shape != "sphere" else None)
        # So does the ribbon model, and its camera processes every whole frame.
        self.ribbon = (RibbonRenderer(self, settings, shape, seed)
                       if settings.flame_model == "ribbon" and shape != "sphere" else None)
        self.sensor: (RibbonSensor | QuillSensor | LiftedSensor | TuftSensor | PlateSensor
                      | TwigSensor | None) = (
            RibbonSensor(camera, seed) if settings.flame_model == "ribbon" else None)
        # The quill model draws the whole brand with its lens's glare, and its camera
        # processes every whole frame.
        self.quill = (QuillRenderer(self, settings, shape, seed)
                      if settings.flame_model == "quill" and shape != "sphere" else None)
        if settings.flame_model == "quill":
            self.sensor = QuillSensor(camera, seed)
        # So does the held-out lifted model, with its lens's defocus, keeping the light above
        # 255 for its camera's tone curve.
        self.lifted = None
        if settings.flame_model == "lifted":
            lifted_sensor = LiftedSensor(camera, settings, seed)
            self.sensor = lifted_sensor
            if shape != "sphere":
                self.lifted = LiftedRenderer(self, settings, shape, seed, lifted_sensor)
        # And the held-out tuft model, whose camera shakes, steps its gain and has a knee.
        self.tuft = None
        if settings.flame_model == "tuft":
            tuft_sensor = TuftSensor(camera, settings, seed)
            self.sensor = tuft_sensor
            if shape != "sphere":
                self.tuft = TuftRenderer(self, settings, shape, seed, tuft_sensor)
        # And the held-out plate model, whose camera bands, tints, adds its noise and JPEGs.
        self.plate = None
        if settings.flame_model == "plate":
            plate_sensor = PlateSensor(camera, settings, seed)
            self.sensor = plate_sensor
            if shape != "sphere":
                self.plate = PlateRenderer(self, settings, shape, seed, plate_sensor)
        # And the held-out twig model, whose camera denoises in time and sharpens.
        self.twig = None
        if settings.flame_model == "twig":
            self.sensor = TwigSensor(camera, settings, seed)
            if shape != "sphere":
                self.twig = TwigRenderer(self, settings, shape, seed)

    # -- geometry per sub-frame ----------------------------------------------------------------
    def _led_dirs(self, p: np.ndarray) -> np.ndarray:
        """Unit directions (K, 3) from point p (3,) to the nearest point of each LED strip."""
        dirs = []
        for corner, (z0, z1) in self.led_segments:
            z = float(np.clip(p[2], z0, z1))
            h = float(self.tunnel.half_width(z))
            q = np.array([corner[0] * h, corner[1] * h, z])
            v = q - p
            dirs.append(v / max(float(np.linalg.norm(v)), 1e-9))
        return np.array(dirs) if dirs else np.zeros((0, 3))

    def _mirror(self, pts: np.ndarray, face: str | None) -> np.ndarray:
        if face is None:
            return pts
        n, d, _ = self.mirrors[face]
        flat = pts.reshape(-1, 3)
        return (flat - 2.0 * (flat @ n - d)[:, None] * n[None, :]).reshape(pts.shape)

    def _mirror_vec(self, v: np.ndarray, face: str | None) -> np.ndarray:
        if face is None:
            return v
        n = self.mirrors[face][0]
        return v - 2.0 * (v @ n)[..., None] * n

    def layers(self, states: list[dict], times: np.ndarray, light: float,
               face: str | None = None) -> list[_Layer]:
        """The primitives of each sub-frame (one :class:`_Layer` per state).

        Each state holds position (3,), R (3, 3), dims (3,), flame, glow (floats) and phase (str)
        at the matching time in ``times``; ``light`` is the LED gain; ``face`` renders the mirror
        image in that window (a ghost). All points of all sub-frames are projected in one call.
        """
        cam = self.camera
        mid = states[len(states) // 2]
        p_mid = mid["position"]
        albedo = (np.asarray(self.s.body_albedo, float) if self.s.body_albedo is not None
                  else _ALBEDO.get(str(mid["phase"]), _ALBEDO["glowing"]))
        # Lighting changes slowly: evaluate it once per frame, at the exposure centre.
        irr = float(led_irradiance(self.tunnel, p_mid[None])[0]) * light + 0.03
        dirs = self._led_dirs(p_mid)
        inert = self.s.body_albedo is not None
        pts: list[np.ndarray] = []
        plans = []
        for st, t in zip(states, times, strict=True):
            p, R, dims = st["position"], st["R"], st["dims"]
            plan: dict = {"start": sum(len(x) for x in pts)}
            if self.shape == "sphere":
                rim = _sphere_rim(self._mirror(p, face), 0.5 * float(np.max(dims)), self.eye)
                plan["rim"] = len(rim)
                pts.append(rim)
            elif self.shape == "cylinder":
                ends = cylinder_points(p, R, dims)
                # Lambert shading of the side facing the camera (its normal: the view direction
                # without its component along the axis).
                view = self._mirror_vec(self.eye - self._mirror(p, face), face)
                ax = R[:, 0]
                nrm = view - (view @ ax) * ax
                nrm = nrm / max(float(np.linalg.norm(nrm)), 1e-9)
                lam = float(np.clip(dirs @ nrm, 0.0, None).mean()) if len(dirs) else 0.5
                plan.update(hull=len(ends), shade_one=0.3 + 0.9 * lam)
                pts.append(self._mirror(ends, face))
            else:
                if self.shape == "bark":
                    fc, frot, fdims = bark_facets(dims)
                    pieces = [(p + R @ fc[j], R @ frot[j], fdims) for j in range(len(fc))]
                else:
                    pieces = [(p, R, dims)]
                facing_all, shade_all = [], []
                for pc, Rc, dc in pieces:
                    quads = slab_corners(pc, Rc, dc)                   # (6, 4, 3)
                    normals = np.array([Rc[:, ax] * sg for ax, sg in _FACE_AXES])
                    facing_all.append(np.einsum(
                        "ij,ij->i", self._mirror_vec(normals, face),
                        self.eye - self._mirror(quads.mean(axis=1), face)) > 0)
                    lam = (np.clip(normals @ dirs.T, 0.0, None).mean(axis=1) if len(dirs)
                           else np.full(6, 0.5))
                    shade_all.append(0.3 + 0.9 * lam)
                    pts.append(self._mirror(_densify(quads), face).reshape(-1, 3))
                plan.update(facing=np.concatenate(facing_all), shade=np.concatenate(shade_all))
            glow = float(st["glow"]) * self.s.glow_gain
            if (glow > 1e-3 and self.s.glow_patches and not inert
                    and self.shape != "sphere"):
                local = np.zeros((self.s.glow_patches, 3))
                sizes = np.zeros(self.s.glow_patches)
                for j in range(self.s.glow_patches):
                    axis, sign = _FACE_AXES[int(self.patch_face[j])]
                    u_ax, v_ax = [i for i in range(3) if i != axis]
                    local[j, axis] = 0.5 * sign * dims[axis]
                    local[j, u_ax] = self.patch_uv[j, 0] * dims[u_ax]
                    local[j, v_ax] = self.patch_uv[j, 1] * dims[v_ax]
                    sizes[j] = self.patch_size[j] * min(dims[u_ax], dims[v_ax])
                pulse = 0.8 + 0.2 * np.sin(2 * np.pi * self.patch_freq * t + self.patch_phase)
                plan.update(glow=glow, patch_size=sizes,
                            patch_int=glow * self.patch_strength * pulse)
                pts.append(self._mirror(p + local @ R.T, face))
            fl = float(st["flame"]) * self.s.flame_gain
            if self.s.flame_model != "twin" and not inert:
                em = flame_emitters(self.s.flame_model, p, R, dims, fl, glow_level(st, self.s),
                                    float(t), self.flame_random, self.s.flame_wobble,
                                    self.s.flame_height / 0.12)
                if len(em.points):
                    plan["puffs"] = em
                    pts.append(self._mirror(em.points, face))
                    pts.append(self._mirror(em.points + [0.0, 0.0, 0.01], face))
            elif fl > 1e-3 and self.s.flame_height > 0 and not inert:
                n_c = 8
                f = np.arange(n_c - 1, -1, -1) / (n_c - 1)     # tip first: the base overwrites
                height = self.s.flame_height * fl
                r0 = 0.25 * self.s.flame_width * (dims[0] + dims[1]) * (0.7 + 0.3 * fl)
                sway = np.array([
                    np.sin(2 * np.pi * self.wobble_freq[0] * t + self.wobble_phase[0]).mean(),
                    np.sin(2 * np.pi * self.wobble_freq[1] * t + self.wobble_phase[1]).mean(),
                    0.0])
                centres = (p + np.outer(height * f, [0.0, 0.0, 1.0])
                           + np.outer(self.s.flame_wobble * height * f**1.5, sway))
                plan.update(flame_r=r0 * (1 - 0.85 * f**1.2), flame_int=fl * (1.0 - 0.6 * f))
                pts.append(self._mirror(centres, face))
            plans.append(plan)
        if not pts:
            return []
        allp = np.concatenate(pts)
        uv_all = cam.project(allp)
        depth_all = cam.depth(allp)
        out = []
        for plan in plans:
            i = plan["start"]
            polys, spots, flame = [], [], []
            if "rim" in plan:
                uv = uv_all[i:i + plan["rim"]]
                i += plan["rim"]
                if np.all(np.isfinite(uv)):
                    polys.append((uv, (albedo * 0.8 * irr * 255.0)[::-1]))
            elif "hull" in plan:
                uv = uv_all[i:i + plan["hull"]]
                i += plan["hull"]
                if np.all(np.isfinite(uv)):
                    polys.append((uv, (albedo * plan["shade_one"] * irr * 255.0)[::-1]))
            if "facing" in plan:
                n_e = 4 * len(_EDGE_T)
                n_q = len(plan["facing"])
                uv6 = uv_all[i:i + n_q * n_e].reshape(n_q, n_e, 2)
                i += n_q * n_e
                for k in np.nonzero(plan["facing"])[0]:
                    if np.all(np.isfinite(uv6[k])):
                        polys.append((uv6[k], (albedo * plan["shade"][k] * irr * 255.0)[::-1]))
            if "glow" in plan:
                n_p = len(plan["patch_size"])
                uv, dep = uv_all[i:i + n_p], depth_all[i:i + n_p]
                i += n_p
                # A dim glow of the whole charred surface, and brighter patches.
                spots.append((None, 0.0, (_GLOW_RGB * 0.2 * plan["glow"])[::-1]))
                for j in range(n_p):
                    if dep[j] > 0 and np.all(np.isfinite(uv[j])):
                        r_px = plan["patch_size"][j] * self.f_px / dep[j]
                        spots.append((uv[j], max(r_px, 0.5),
                                      (_GLOW_RGB * plan["patch_int"][j])[::-1]))
            if "flame_r" in plan:
                n_f = len(plan["flame_r"])
                uv, dep = uv_all[i:i + n_f], depth_all[i:i + n_f]
                i += n_f
                for j in range(n_f):
                    if dep[j] > 0 and np.all(np.isfinite(uv[j])):
                        flame.append((uv[j], max(plan["flame_r"][j] * self.f_px / dep[j], 0.5),
                                      float(plan["flame_int"][j])))
            puffs = []
            if "puffs" in plan:
                em = plan["puffs"]
                n_p = len(em.points)
                uv, dep = uv_all[i:i + n_p], depth_all[i:i + n_p]
                uv_up = uv_all[i + n_p:i + 2 * n_p]
                i += 2 * n_p
                smoke_rgb = (_SMOKE_LIGHT * irr)[::-1]
                for j in range(n_p):
                    d = uv_up[j] - uv[j]
                    norm = float(np.hypot(*d))
                    if dep[j] <= 0 or not np.all(np.isfinite(uv[j])) or not np.isfinite(norm):
                        continue
                    ax = d / norm if norm > 1e-9 else np.array([0.0, -1.0])
                    k_px = self.f_px / dep[j]
                    # Along the flow the puff is foreshortened as the flow direction is.
                    fore = min(norm / (0.01 * k_px), 1.0) if norm > 1e-9 else 0.0
                    sa = max(float(em.sig_along[j]) * k_px * fore,
                             float(em.sig_across[j]) * k_px * (1 - fore), 0.5)
                    sc = max(float(em.sig_across[j]) * k_px, 0.5)
                    op = float(em.opacity[j])
                    rgb = (em.rgb[j] * smoke_rgb[::-1] if op > 0 else em.rgb[j] * 255.0)[::-1]
                    puffs.append((uv[j], ax, sa, sc, rgb.astype(float), op))
            out.append(_Layer(polys, spots, flame, puffs))
        return out

    def flame_sigma(self, state: dict) -> float:
        """Softness (px) of the flame's edges for the body at ``state``."""
        depth = float(self.camera.depth(np.asarray(state["position"])[None])[0])
        r0 = 0.25 * self.s.flame_width * (state["dims"][0] + state["dims"][1])
        return 0.35 * r0 * self.f_px / max(depth, 1e-3)

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the body (ghosts first, then body and flame) averaged over sub-frame ``states``
        at ``times`` (one per sub-frame) into ``frame`` (H, W, 3) uint8, in place."""
        if self.soot is not None:
            self.soot.draw(frame, states, times, light, ghosts)
            return
        if self.ribbon is not None:
            self.ribbon.draw(frame, states, times, light, ghosts)
            return
        if self.quill is not None:
            self.quill.draw(frame, states, times, light, ghosts)
            return
        if self.lifted is not None:
            self.lifted.draw(frame, states, times, light, ghosts)
            return
        if self.tuft is not None:
            self.tuft.draw(frame, states, times, light, ghosts)
            return
        if self.plate is not None:
            self.plate.draw(frame, states, times, light, ghosts)
            return
        if self.twig is not None:
            self.twig.draw(frame, states, times, light, ghosts)
            return
        ss = self.s.supersample
        sigma = self.flame_sigma(states[len(states) // 2])
        if ghosts and self.s.ghost_gain > 0:
            for face in self.mirrors:
                composite_layers(frame, self.layers(states, times, light, face),
                                 self.window_masks[face], self.scene.reflectance,
                                 self.s.ghost_gain, ss, sigma)
        composite_layers(frame, self.layers(states, times, light), self.scene.aperture, None,
                         1.0, ss, sigma)

    def finish(self, frame: np.ndarray) -> None:
        """The appearance's own camera processing of a whole frame (H, W, 3), in place, before
        the sensor noise: the ``ribbon``, ``quill``, ``lifted``, ``tuft`` and ``plate`` cameras'
        responses (the ``tuft`` camera's shake and auto-gain too; the ``plate`` camera's bands,
        noise and JPEG); nothing for the other looks."""
        if self.sensor is not None:
            self.sensor.apply(frame)

    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the shed embers alive at sub-frame ``times`` (n,) into ``frame``, in place."""
        if self.soot is not None:
            self.soot.draw_embers(frame, embers, times)
            return
        if self.ribbon is not None:
            self.ribbon.draw_embers(frame, embers, times)
            return
        if self.quill is not None:
            self.quill.draw_embers(frame, embers, times)
            return
        if self.lifted is not None:
            self.lifted.draw_embers(frame, embers, times)
            return
        if self.tuft is not None:
            self.tuft.draw_embers(frame, embers, times)
            return
        if self.plate is not None:
            self.plate.draw_embers(frame, embers, times)
            return
        if self.twig is not None:
            self.twig.draw_embers(frame, embers, times)
            return
        if self.s.ember_gain <= 0:
            return
        cam = self.camera
        for ember in embers:
            et = np.asarray(ember.times, float)
            if len(et) == 0 or times[-1] < et[0] or times[0] > et[-1]:
                continue
            layers = []
            for t in times:
                if t < et[0] or t > et[-1]:
                    layers.append(_Layer([], [], []))
                    continue
                pos = np.array([np.interp(t, et, ember.positions[:, i]) for i in range(3)])
                bright = float(np.interp(t, et, ember.brightness)) * self.s.ember_gain
                uv = cam.project(pos[None])[0]
                depth = float(cam.depth(pos[None])[0])
                if depth <= 0 or not np.all(np.isfinite(uv)) or bright <= 0:
                    layers.append(_Layer([], [], []))
                    continue
                r_px = max(0.5 * float(ember.size) * self.f_px / depth, 0.6)
                layers.append(_Layer([], [(uv, r_px, (_EMBER_RGB * bright)[::-1])], []))
            composite_embers(frame, layers, self.scene.aperture, self.s.supersample)


def composite_embers(frame: np.ndarray, layers: list[_Layer], mask: np.ndarray, ss: int) -> None:
    """Additive composite of emitting dots (embers) averaged over sub-frames."""
    import cv2

    box = _bbox(layers)
    if box is None:
        return
    h, w = frame.shape[:2]
    x0, y0 = max(0, int(np.floor(box[0])) - 2), max(0, int(np.floor(box[1])) - 2)
    x1, y1 = min(w, int(np.ceil(box[2])) + 3), min(h, int(np.ceil(box[3])) + 3)
    if x1 <= x0 or y1 <= y0 or not np.any(mask[y0:y1, x0:x1]):
        return
    rw, rh = x1 - x0, y1 - y0
    acc = np.zeros((rh * ss, rw * ss, 3), np.float32)
    shift = 4
    scale = ss * (1 << shift)
    off = np.array([x0 - 0.5, y0 - 0.5])
    for layer in layers:
        for c, r, rgb in layer.spots:
            cc = np.rint((c - off) * scale - 0.5 * (1 << shift)).astype(np.int32)
            cv2.circle(acc, (int(cc[0]), int(cc[1])), max(1, int(r * scale)),
                       tuple(float(x) for x in rgb), -1, cv2.LINE_8, shift)
    e = cv2.resize(acc, (rw, rh), interpolation=cv2.INTER_AREA) / float(len(layers))
    roi = frame[y0:y1, x0:x1].astype(np.float32)
    roi += e * mask[y0:y1, x0:x1, None]
    frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)
