"""The detector's settings (:class:`DetectParams`), the experiment file's ``[detect]`` table.

Read by every part of detection: the per-camera pass, the tracker, the chunked runner (whose
resume fingerprint is :meth:`DetectParams.fingerprint`) and the stage.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.config import settings_from_table
from fbtrack.errors import InputError

__all__ = ["DetectParams"]


@dataclass(frozen=True)
class DetectParams:
    """Settings of the detector; the experiment file's ``[detect]`` table overrides any of them.

    Attributes
    ----------
    threshold: binary threshold on 8-bit grey of the frame difference (paper: 20).
    background_threshold: threshold on the difference to the background (grey levels); with
        ``background_noise_k`` it is the ceiling of the noise-adaptive threshold.
    background_noise_k: the background threshold adapts to the image noise: this many robust
        standard deviations of the region's background difference (a dark glowing or burnt-out
        body on a dark screen differs by only 10-20 grey levels, the noise there by ~2), kept
        between ``background_min_threshold`` and ``background_threshold`` (0: fixed threshold).
    background_min_threshold: floor of the noise-adaptive background threshold (grey levels).
    background_relative: the background threshold is at least this fraction of the
        background's level at the pixel (bright walls near saturation are noisier).
    ghost_frames, ghost_fraction: a side view's blob still for ``ghost_frames`` frames whose
        pixels differ from the empty tunnel lit before insertion on fewer than
        ``ghost_fraction`` of them is a ghost of the running background (it learnt the body
        where it hovered), not the body: dropped like a static change (0: off).
    background_hysteresis: keep only the background-difference pixels 8-connected (at the
        threshold) to a core above 1.5 times it (:func:`~fbtrack.detect.filters.hysteresis`): the
        compressed video's speckle over a high-contrast texture (a dot grid) is not chained to
        the body.
    core_pixels: a core pixel has at least this many of its 3 x 3 pixels above 1.5 times the
        threshold (1: any pixel above it).
    hysteresis_reach: within this many body diagonals (plus the join distance) of the
        prediction the hysteresis keeps every pixel (0: none): the middle of the body, which a
        dim body over a dark texture shows only in fragments without a core (0.35: a little
        less than the body's half-extent, so speckle beside it stays out).
    repeat_ratio: a frame whose whole-frame change from its predecessor is below this fraction
        of its neighbours' is a picture the recorder repeated; its detection is removed and
        ``repeated`` set (:mod:`fbtrack.detect.repeats`; 0: the check is off).
    radius_factor: candidates are kept within this many sample sizes of the prediction (paper: 2).
    radius_px: fixed search radius in px instead (None: from the sample size and camera model).
    min_radius_factor: the iterative outlier gate never shrinks below this many sample sizes.
    k_sigma: iterative outlier gate, in RMS distances of the kept points.
    join_factor: pixels closer than this many sample sizes belong to one blob.
    ember_fraction: blobs smaller than this fraction of the main blob are embers/flicker.
    min_blob_fraction: smallest accepted blob, as a fraction of the sample's smallest face (px^2).
    max_blob_factor: a search candidate larger than this many times the largest face is rejected.
    coast_frames: frames a lost track is extrapolated at constant velocity.
    lost_frames: frames without a detection before the global search takes over.
    reacquire_frames: frames after a loss during which the sample is also looked for around its
        last position (coasting at its last velocity) in the difference to the running
        background, which excludes the sample: a slow dark sample the frame difference cannot
        see is found again there (0: off, only the global search).
    search_growth: the radius of that local search grows by this many sample sizes per missed
        frame, up to ``max_search_factor`` sample sizes.
    max_search_factor: largest radius of the local re-acquisition search, in sample sizes.
    reacquire_coast: a sample lost where the camera cannot see is also looked for (every other
        frame) where its last velocity takes it, for up to this many frames of motion.
    partial_fraction: a body cut by a mount, the beam or the image edge is still a detection
        (its centre completed from the recent whole body's extent) when at least this fraction
        of its usual pixel count is seen and the completed centre is visible (0: every cut
        body is marked occluded, as the paper's method would lose it).
    partial_margin: the completed centre of a cut body must be visible this many sample sizes
        further towards the cut (the completion is rough; a body half behind a mount is
        hidden).
    confirm_frames: frames a new (automatic) track must be seen consistently before it is used.
    search_every: once the track is lost for ``lost_frames``, the global search runs on every
        n-th frame only (the experiment's side views use 2 when ``refill`` is on: their frames
        between are looked at again with the other views' help).
    refill: after the first pass, look again where a side view lost the sample while the other
        two views saw it, predicting from their 3D position (:func:`fbtrack.detect.
        refill_camera`): the frames after a window mount are found at once.
    coarse_factor: block size (power of two) of the global search; 0 picks it from the sample size.
    chunk_frames: frames per resumable chunk.
    use_background: use the background (lit frames before insertion, then kept up to date) to
        find the whole body.
    search_background: let the global search also use the background difference, so a sample
        that never moves is found (off by default: static scene changes such as LED strips whose
        level drifts from the background then compete with the sample).
    background_frames: frames before insertion used for the first background (consecutive).
    background_every: frames between updates of the running background (0: never update, the
        static pre-insertion background as before); :class:`RunningBackground`.
    gain_normalise: compare each frame with the background at the frame's measured LED gain.
    flame_correction: where the flow direction is across the image (side views), take the
        body's centre at the blob's waist instead of its centroid (:func:`~fbtrack.detect.
        filters.body_centre`), so the flame rising above the body does not bias it.
    body_model: how a side view's body centre under a flame is checked (issue 12): ``"edge"``
        (default) takes a body cue (the pixels hiding a bright wall, the body's outline, a
        width profile that peaks within the body) only where it agrees with the blob's
        upstream edge and the sample's size, and else the centre from that edge alone
        (:func:`~fbtrack.detect.filters.edge_centre`), with its 1-sigma in ``u_sd, v_sd``;
        ``"waist"`` is the detector before issue 12 (the cue always; the same ``u_sd, v_sd``).
    edge_standoff: the largest stand-off of a flame's luminous zone upstream of the body, in
        sample sizes (the flame sheet on the windward face, blurred).
    edge_rounded: the share (0..1) of bodies with edges worn round (a chunk, a quill: the
        ellipsoid inscribed in the sample's box) in the body's extent below its centre that the
        upstream-edge cue assumes (:func:`~fbtrack.detect.filters.upstream_edge_offset`); the
        rest are boxes (a flat slab's corners). 0.5 where the shape is not known; 0 for slabs
        with sharp corners, 1 for rounded chunks.
    plume_rules: issue 12's rules that tell the body from its plume, from what physics
        guarantees (:mod:`fbtrack.detect.plume`): the flame, smoke and sparks go downstream, so
        a side view's global search drops a candidate lying in another's plume, its
        background difference adds to the moving body no pixel upstream of it nor far across
        (:meth:`CameraTracker._refine`) and, with no frame difference, no second blob; the
        top view takes a blob larger than the body can show, or one of lit smoke, at its warm
        core, and states a wide ``u_sd, v_sd`` where none shows
        (:meth:`CameraTracker._core_centre`). False: the detector before them.
    cue_calibration: learn the side views' inferred body cues' along-flow bias while flaming
        from the run itself, against the frames where the body shows directly, and move them
        back by it, or state the possible pull in ``pull_sd`` where the run cannot tell
        (:mod:`fbtrack.detect.cue_calibration`). False: the cues as found.
    plume_reach: how far downstream of the body (sample sizes) a bright thing on its line
        along the flow is taken for its plume: a flame of 1-3 sample sizes and the smoke
        from its tip.
    plume_angle: the plume's half-angle (rad) about the flow: a turbulent plume spreads at about
        0.12 rad (Morton-Taylor-Turner, 6/5 of an entrainment constant of 0.1), doubled and more
        for the sway and puffing of the flame and the meander of its smoke.
    core_area: a top-view blob larger than this many times the body's largest view (px^2) is
        the body under a diffuse plume, and its centre its warm core's (4: the envelope flame
        wraps the body, seen along the flow at most twice the body's extent across).
    noise_fraction: a pixel whose difference exceeds the threshold in more than this fraction of
        the background frames (flickering LEDs, hot pixels) is ignored.
    reflection_cameras: cameras whose window reflections are predicted and rejected.
    velocity_gain: weight of the newest displacement in the velocity estimate (0..1).
    batch_size: frames per batch of the kornia backend.
    threads: decoder threads (0: FFmpeg's choice).
    prefetch: frames decoded ahead by a background thread while the tracker works (0: none).
    max_length_mismatch: s; a video whose part after insertion is shorter than the longest by more
        than this is an input error.
    sample_size: m, overrides the sample file's size (longest dimension).
    init: first positions per camera, distorted px ``{cam: (u, v)}`` (``[detect.init]``).
    phase: the ``[detect.phase]`` table, passed to the phase classifier.
    """

    threshold: float = 20.0
    background_threshold: float = 20.0
    background_noise_k: float = 5.0
    background_min_threshold: float = 6.0
    background_relative: float = 0.05
    ghost_frames: int = 4
    ghost_fraction: float = 0.25
    background_hysteresis: bool = True
    core_pixels: int = 5
    hysteresis_reach: float = 0.35
    repeat_ratio: float = 0.1
    radius_factor: float = 2.0
    radius_px: float | None = None
    min_radius_factor: float = 0.5
    k_sigma: float = 2.5
    join_factor: float = 0.08
    ember_fraction: float = 0.15
    min_blob_fraction: float = 0.05
    max_blob_factor: float = 6.0
    coast_frames: int = 8
    lost_frames: int = 20
    reacquire_frames: int = 300
    search_growth: float = 0.1
    max_search_factor: float = 5.0
    reacquire_coast: int = 30
    partial_fraction: float = 0.25
    partial_margin: float = 0.2
    confirm_frames: int = 3
    search_every: int = 1
    refill: bool = True
    coarse_factor: int = 0
    chunk_frames: int = 300
    use_background: bool = True
    search_background: bool = False
    background_frames: int = 30
    background_every: int = 10
    gain_normalise: bool = True
    flame_correction: bool = True
    body_model: str = "edge"
    edge_standoff: float = 0.1
    edge_rounded: float = 0.5
    plume_rules: bool = True
    cue_calibration: bool = True
    plume_reach: float = 8.0
    plume_angle: float = 0.3
    core_area: float = 4.0
    noise_fraction: float = 0.1
    reflection_cameras: tuple[str, ...] = ("top",)
    velocity_gain: float = 0.5
    batch_size: int = 16
    threads: int = 0
    prefetch: int = 4
    max_length_mismatch: float = 0.5
    sample_size: float | None = None
    init: dict[str, tuple[float, float]] = field(default_factory=dict)
    phase: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, path: str | Path | None = None
                  ) -> DetectParams:
        """Validated parameters from a ``[detect]`` table; errors name the file and the key
        (:func:`fbtrack.config.settings_from_table`, with converters for the tables)."""
        def init_table(value: Any) -> dict[str, tuple[float, float]]:
            if not isinstance(value, dict):
                raise ValueError("must be a table of camera = [u, v]")
            init = {}
            for cam, uv in value.items():
                arr = np.asarray(uv, float) if isinstance(uv, list | tuple) else None
                if arr is None or arr.shape != (2,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"{cam} must be [u, v] (px), got {uv!r}")
                init[str(cam)] = (float(arr[0]), float(arr[1]))
            return init

        def phase_table(value: Any) -> dict[str, Any]:
            if not isinstance(value, dict):
                raise ValueError("must be a table")
            return dict(value)

        def camera_names(value: Any) -> tuple[str, ...]:
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ValueError("must be a list of camera names")
            return tuple(value)

        out = settings_from_table(cls, data, "detect", path, custom={
            "init": init_table, "phase": phase_table, "reflection_cameras": camera_names})
        params = cls(**out)
        if not 0 <= params.threshold <= 255 or not 0 <= params.background_threshold <= 255:
            raise InputError("[detect] threshold and background_threshold must be in 0..255 "
                             "(8-bit grey levels)", path)
        if params.radius_factor <= 0 or params.chunk_frames < 1 or params.confirm_frames < 1:
            raise InputError("[detect] radius_factor, chunk_frames and confirm_frames must be > 0",
                             path)
        if params.coarse_factor and params.coarse_factor & (params.coarse_factor - 1):
            raise InputError("[detect] coarse_factor must be a power of two (or 0 for auto)", path)
        if not 1 <= params.core_pixels <= 9:
            raise InputError("[detect] core_pixels must be in 1..9 (of a pixel's 3 x 3)", path)
        if not 0 < params.velocity_gain <= 1:
            raise InputError("[detect] velocity_gain must be in (0, 1]", path)
        if params.plume_reach <= 0 or not 0 < params.plume_angle < 1.5 or params.core_area < 1:
            raise InputError("[detect] plume_reach must be > 0 (sample sizes), plume_angle in "
                             "(0, 1.5) rad and core_area >= 1 (times the body's largest view)",
                             path)
        if params.ghost_frames < 0 or not 0 < params.ghost_fraction < 1:
            raise InputError("[detect] ghost_frames must be >= 0 (0: off) and ghost_fraction in "
                             "(0, 1)", path)
        if not 0 <= params.edge_rounded <= 1:
            raise InputError(f"[detect] edge_rounded must be in [0, 1] (the share of bodies "
                             f"with rounded edges), got {params.edge_rounded!r}", path)
        if params.body_model not in ("edge", "waist"):
            raise InputError(f"[detect] body_model must be 'edge' or 'waist', got "
                             f"{params.body_model!r}", path)
        return params

    def fingerprint(self) -> str:
        """A short hash of the settings that change the detections (for resuming)."""
        d = asdict(self)
        for key in ("batch_size", "threads", "prefetch", "phase", "max_length_mismatch"):
            d.pop(key)
        return hashlib.sha1(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()[:16]
