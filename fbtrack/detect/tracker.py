"""The per-camera detection loop: the paper's steps frame by frame, made robust.

For each frame after insertion (:meth:`CameraTracker.step`):

1. Predict the sample's position: the projection of a 3D estimate when one is given (the top view
   uses the side views), else the last detection moved at constant velocity (coasting a few
   frames), else none (global search).
2. Frame difference and threshold on the dynamic ROI around the prediction (paper); candidates
   within ``radius_factor`` sample sizes of it (paper: twice the sample size); grouped into blobs
   so that embers (small independent blobs) and flicker are rejected as a whole, reflections are
   rejected at their predicted ghost positions, and the best-scoring blob (size consistent with
   the sample, near the prediction) is kept with the blobs of comparable size around it.
3. Iterative removal of distant points and re-centring (paper), bounding box (paper).
4. Beyond the paper: the whole body is taken from the difference to a static background (built
   from the lit frames before insertion) around that box, removing the lag and edge bias of a
   consecutive-difference centroid; a body that barely moves is still found this way.
5. Occlusion: when the prediction lies where the camera cannot see the section, or the blob is cut
   by a window mount, the beam or the image edge, the frame is marked occluded and no detection is
   invented.

Without a prediction (first frames, or after the track is lost), a global search runs on block
means of the difference image; a new track is accepted only after it has been seen consistently on
``confirm_frames`` frames (the "largest consistent moving bright region"), unless the experiment
file gives the first position (``[detect.init] <cam> = [u, v]``).

:func:`fbtrack.detect.chunks.track_camera` runs the loop over a video in chunks of
``chunk_frames`` frames, resumably; the settings are :class:`fbtrack.detect.params.DetectParams`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from fbtrack.detect.backends import Backend, Frame, Roi
from fbtrack.detect.background import RunningBackground
from fbtrack.detect.filters import (
    Blob,
    blob_score,
    body_centre,
    bounding_box,
    checked_body_centre,
    disk_mask,
    dynamic_roi,
    find_blobs,
    flame_free_centre,
    hysteresis,
    iterative_centroid,
    pull_room,
    reject_embers,
    upstream_edge_offset,
)
from fbtrack.detect.occlusion import (
    OUTSIDE,
    VISIBLE,
    VisibilityMap,
    occluded_points,
    ray_midpoints,
)
from fbtrack.detect.params import DetectParams
from fbtrack.detect.plume import lit_smoke, plume_members, warm_core_centre, warm_pixels
from fbtrack.detect.reflections import (
    Ghost,
    ghost_curve,
    ghost_positions,
    inside_footprint,
    lift_to_height,
    reject_ghosts,
    reject_mutual_ghosts,
)
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.geometry.views import looks_along_flow

__all__ = ["GHOST_STEP", "RAW_COLUMNS", "CameraTracker", "Features", "FrameContext", "Predictor",
           "TrackState", "coarse_factor_for"]

#: Frame index -> the sample's 3D estimate (3,) m in the tunnel frame, or None where unknown
#: (the top view's tracker predicts from the side views).
Predictor = Callable[[int], np.ndarray | None]
#: ``colour_features(bgr_crop, mask) -> {name: value}`` of one detection's box
#: (:func:`fbtrack.detect.phase.colour_features`).
Features = Callable[[np.ndarray, np.ndarray], dict[str, float]]

#: Height step (m) of the ghost curve of a top-view pixel whose depth is unknown (its ray's points
#: over the whole section, :func:`~fbtrack.detect.reflections.ghost_curve`).
GHOST_STEP = 0.02

#: Columns of the per-camera rows the tracker produces (pixel columns are distorted, raw px).
RAW_COLUMNS = ("camera", "frame", "pts", "u_raw", "v_raw", "xmin", "ymin", "xmax", "ymax",
               "n_pixels", "quality", "occluded", "u_sd", "v_sd", "centre_cue", "cue_room",
               "cue_scale", "flow_u", "flow_v", "sd_along", "sd_across")


# ---------------------------------------------------------------------------------------------
# Tracker state
# ---------------------------------------------------------------------------------------------
@dataclass
class TrackState:
    """What the tracker carries from frame to frame (JSON-serialisable for resuming).

    ``mode``: "track" or "search"; ``uv`` last detection (px) and ``vel`` (px/frame);
    ``last_frame``: index of the last detection; ``misses``: frames since; ``chains``: candidate
    tracks of the global search, each ``{"frames": [...], "uv": [[u, v], ...]}``; ``last_pred``:
    the last prediction (px) for the occlusion flag while searching; ``ref``: the running
    average ``[width, height, n_pixels]`` (px) of the whole (uncut) detections, to complete a
    body cut by a mount or the image edge; ``pending``: ``[frame, u, v]`` of the local
    re-acquisition's unconfirmed finds; ``hidden_loss``: the track was lost where the camera
    cannot see (behind a mount, out of the image), so the search's frames are occluded;
    ``still``: ``[frames, u, v]``, how many frames in a row the detection has not moved a tenth
    of the sample size from ``(u, v)`` (side views, ``plume_rules``; None: no detection);
    ``wall_run``: how many of those frames, the latest last and in a row, the still blob showed
    the empty tunnel (:meth:`CameraTracker._shows_the_wall`): a ghost's frames, dropped
    together once it is recognised.
    """

    mode: str = "search"
    uv: list[float] | None = None
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0])
    last_frame: int = -1
    misses: int = 0
    chains: list[dict[str, Any]] = field(default_factory=list)
    last_pred: list[float] | None = None
    ref: list[float] | None = None
    pending: list[list[float]] = field(default_factory=list)
    hidden_loss: bool = False
    still: list[float] | None = None
    wall_run: int = 0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TrackState:
        return cls(**data)


@dataclass
class _Found:
    centre: np.ndarray
    box: tuple[float, float, float, float]
    n_pixels: int
    quality: float
    points: np.ndarray
    partial: bool = False        # cut by a mount, the beam or the image edge; centre inferred
    # The centre's 1-sigma (px) along the flow direction ``flow`` (unit (2,), None: isotropic)
    # and across it; None: not yet set (:meth:`CameraTracker._centre_sd` fills it).
    sd_along: float | None = None
    sd_across: float | None = None
    flow: np.ndarray | None = None
    # Which cue placed the centre (docs/formats.md ``centre_cue``) and how far
    # (px) downstream of the lowest centre a body of this size could have it may lie (the room
    # a flame had to pull it; NaN where no flame check ran).
    cue: str = "blob"
    room: float = float("nan")
    scale: float = float("nan")                  # px per m along the flow at the body


@dataclass
class FrameContext:
    """What one frame's processing learns and its later steps read: made anew by
    :meth:`CameraTracker.step` for every frame and passed to the helpers that set or read it
    (nothing of it outlives the frame; what does is in :class:`TrackState`).

    ``static``: the frame's blob is a static change of the scene, not the body
    (:meth:`CameraTracker._unless_static`); ``radius``: the local search radius (px), None
    for the normal one; ``keep_out``: the centre (2,) px of the region searched for a lost
    sample, kept out of the running background; ``ghosts``: the predicted reflections of the
    prediction, ``ghost_gap`` (px) their thinning for the background's keep-out boxes (0: none);
    ``cut_hidden``: the frame's cut body has its centre out of sight; ``centre_spread``: the
    body-centre step's ``(sd_along, sd_across, flow)`` (px, px, unit (2,) or None) for the
    row's ``u_sd, v_sd`` (None: the sub-pixel floor); ``core_box``: the top view's warm core's
    box (xmin, ymin, xmax, ymax) px, joined to the blob's; ``dropped``: why the frame's blob
    was dropped (``"static"``, ``"ghost"``; empty: it was not); ``ghost_back``: the frames
    before this one that held the same ghost (their rows are dropped too).
    """

    static: bool = False
    dropped: str = ""
    ghost_back: int = 0
    radius: float | None = None
    keep_out: np.ndarray | None = None
    ghosts: list[Ghost] = field(default_factory=list)
    ghost_gap: float = 0.0
    cut_hidden: bool = False
    centre_spread: tuple[float, float, np.ndarray | None] | None = None
    core_box: tuple[float, float, float, float] | None = None
    centre_cue: str = "blob"
    centre_room: float = float("nan")
    centre_scale: float = float("nan")


def _uv_sd(found: _Found) -> tuple[float, float]:
    """The 1-sigma (px) of a detection's centre along image u and v: its spread along and
    across the flow turned into the image axes (the square roots of the covariance's diagonal
    ``sd_along^2 f f^T + sd_across^2 g g^T``, ``g`` perpendicular to the flow ``f``)."""
    along = found.sd_along if found.sd_along is not None else np.nan
    across = found.sd_across if found.sd_across is not None else along
    if found.flow is None:
        return float(along), float(along)
    f = np.asarray(found.flow, float)
    cov = along**2 * np.outer(f, f) + across**2 * np.outer([-f[1], f[0]], [-f[1], f[0]])
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


def _overlap(a: tuple[float, ...], b: tuple[float, ...], grow: float) -> bool:
    """Whether boxes ``a`` and ``b`` (xmin, ymin, xmax, ymax) overlap once ``b`` is grown by
    ``grow`` px on every side."""
    return a[0] <= b[2] + grow and a[2] >= b[0] - grow and a[1] <= b[3] + grow and \
        a[3] >= b[1] - grow


def _core_pixels(blob: Blob, mask: np.ndarray, roi: Roi) -> int:
    """How many of a blob's pixels are set in ``mask`` (h, w) of region ``roi``."""
    u = blob.points[:, 0].astype(int) - roi[0]
    v = blob.points[:, 1].astype(int) - roi[1]
    return int(mask[v, u].sum())


# ---------------------------------------------------------------------------------------------
# The tracker
# ---------------------------------------------------------------------------------------------
class CameraTracker:
    """Frame-by-frame detection for one camera.

    Parameters
    ----------
    camera: the calibrated camera at the video's resolution.
    tunnel: the tunnel model (occlusion, reflections, footprint).
    sample_size: sample's characteristic size (longest dimension), m.
    small_face / large_face: the sample's smallest / largest face area, m^2 (blob size range).
    params: detector settings.
    backend: pixel-wise operations (:mod:`fbtrack.detect.backends`).
    vis: visibility map of this camera.
    limited_range: whether frame luma is limited range (thresholds converted accordingly).
    noise_mask: (H, W) bool pixels to ignore (flickering LEDs), or None.
    predictor: frame index -> 3D estimate (3,) m or None (the top view uses the side views).
    features: ``colour_features(bgr_crop, mask) -> dict`` called on each detection's box.
    state: a state to resume from.
    background: the running background (its first estimate is the backend's background); the
        tracker updates it after each frame and hands it to the backend.
    """

    def __init__(self, camera: Camera, tunnel: Tunnel, sample_size: float, small_face: float,
                 large_face: float, params: DetectParams, backend: Backend, vis: VisibilityMap,
                 noise_mask: np.ndarray | None = None,
                 predictor: Predictor | None = None,
                 features: Features | None = None,
                 state: TrackState | None = None,
                 background: RunningBackground | None = None) -> None:
        self.camera, self.tunnel, self.params = camera, tunnel, params
        self.sample_size, self.small_face, self.large_face = sample_size, small_face, large_face
        self.backend, self.vis, self.noise_mask = backend, vis, noise_mask
        # Its complement, once: the candidate region is ANDed with it on every frame.
        self._quiet = None if noise_mask is None else ~noise_mask
        self.predictor, self.features = predictor, features
        self.state = state or TrackState()
        self.running = background
        # The empty tunnel as lit before insertion (a copy: the running background moves on),
        # to tell a ghost of the running background from a body (:meth:`_shows_the_wall`).
        self._wall = None if background is None else np.array(background.background, copy=True)
        # The body's diagonal (m) bounds its extent in any direction: L = size, W = largest face
        # / L, D = smallest face / W.
        w_ = large_face / max(sample_size, 1e-9)
        d_ = small_face / max(w_, 1e-9)
        self.diagonal = float(np.sqrt(sample_size**2 + w_**2 + d_**2))
        self.dims = (float(sample_size), float(w_), float(d_))
        # Where a tumbling body's centre lies downstream of its upstream edge (m): mean, sd,
        # 1st and 99th percentiles, with and without a flame's stand-off (the sample's size only).
        self._edge_flame = upstream_edge_offset(self.dims, params.edge_standoff * sample_size,
                                                rounded=params.edge_rounded)
        self._edge_bare = upstream_edge_offset(self.dims, 0.0, rounded=params.edge_rounded)
        # The largest area (m^2) a slab shows: its face areas' root sum of squares (the body
        # seen along the diagonal of the faces' normals).
        self.largest_view = float(np.sqrt(large_face**2 + small_face**2
                                          + (sample_size * d_) ** 2))
        self._up_cache: dict[tuple[int, int], np.ndarray | None] = {}
        self.reflections = camera.name in params.reflection_cameras
        self._z_guess = 1.0
        self._ppm_cache: dict[tuple[int, int], float] = {}
        w, h = camera.image_size
        self._along_flow = self._flow_direction(np.array([0.5 * w, 0.5 * h]), None) is None
        self._buffers = [np.empty(0, np.float32) for _ in range(3)]
        init = params.init.get(camera.name)
        if init is not None and state is None:
            self.state = TrackState(mode="track", uv=[init[0], init[1]], last_frame=-1)

    # -- geometry helpers ----------------------------------------------------------------------
    def _ppm(self, uv: np.ndarray, point: np.ndarray | None) -> float:
        """px per m at a pixel (cached on a 32 px grid) or at a 3D point."""
        if point is not None:
            return self.camera.pixels_per_metre(point)
        key = (int(uv[0] // 32), int(uv[1] // 32))
        if key not in self._ppm_cache:
            # At the cell's centre, so the value does not depend on the history (resuming).
            uv = (np.asarray(key, float) + 0.5) * 32
            if looks_along_flow(self.camera):
                p = lift_to_height(self.camera, uv, self._z_guess)
            else:
                p = ray_midpoints(self.camera, self.tunnel, uv[None, :])[0]
            if not np.all(np.isfinite(p)):
                p = np.array([0.0, 0.0, self._z_guess])
            self._ppm_cache[key] = self.camera.pixels_per_metre(p)
        return self._ppm_cache[key]

    def _ghosts_at(self, uv: np.ndarray, point: np.ndarray | None) -> list[Ghost]:
        """Predicted reflections of a sample seen at pixel ``uv``: of the 3D estimate when there
        is one, else of the points of the pixel's ray at heights ``GHOST_STEP`` apart over the
        whole section (its depth unknown, the reflection lies somewhere on that curve; a few
        fixed heights miss it where it is steep, as for a sample high up near a window)."""
        if point is not None:
            return ghost_positions(point, self.tunnel, self.camera)
        return ghost_curve(uv, self.tunnel, self.camera, GHOST_STEP)

    def _keep_out_ghosts(self, ctx: FrameContext) -> list[np.ndarray]:
        """This frame's ghost pixels kept out of the background: a curve's points (the depth
        unknown) thinned to about a sample size apart (``ctx.ghost_gap`` px, the keep-out boxes
        are a sample size across); a 3D point's ghosts (gap 0) as they are."""
        if not ctx.ghost_gap or len(ctx.ghosts) < 2:
            return [g.uv for g in ctx.ghosts]
        # Greedy in order: a point is kept when every kept one is at least the gap away. The
        # pairwise distances once (the same float64 hypot as point by point), the loop on floats.
        uv = np.array([g.uv for g in ctx.ghosts], float)
        dist = np.hypot(uv[:, None, 0] - uv[None, :, 0], uv[:, None, 1] - uv[None, :, 1]).tolist()
        gap = ctx.ghost_gap
        kept = [0]
        for i in range(1, len(uv)):
            row = dist[i]
            if min(row[j] for j in kept) >= gap:
                kept.append(i)
        return [ctx.ghosts[i].uv for i in kept]

    def _flow_direction(self, uv: np.ndarray, point: np.ndarray | None) -> np.ndarray | None:
        """Image direction (2,) of the tunnel's +z at a pixel (cached on a 32 px grid), or None
        where the flow is mostly along the line of sight (the top view: its flame lies over the
        body, no correction is needed)."""
        key = (int(uv[0] // 32), int(uv[1] // 32))
        if point is None and key in self._up_cache:
            return self._up_cache[key]
        cell = (np.asarray(key, float) + 0.5) * 32
        p3 = point if point is not None else ray_midpoints(self.camera, self.tunnel,
                                                             cell[None, :])[0]
        out = None
        if np.all(np.isfinite(p3)):
            dz = 0.01
            q = self.camera.project(np.stack([p3, p3 + [0.0, 0.0, dz]]))
            d = (q[1] - q[0]) / dz
            if np.all(np.isfinite(d)) and np.hypot(*d) >= 0.5 * self.camera.pixels_per_metre(p3):
                out = d
        if point is None:
            self._up_cache[key] = out
        return out

    # -- one frame -----------------------------------------------------------------------------
    def step(self, prev: Frame, curr: Frame) -> dict[str, Any]:
        """Process frame ``curr`` (``prev`` is the frame before it) and return its row."""
        st, p = self.state, self.params
        k = curr.index
        point = self.predictor(k) if self.predictor is not None else None
        if point is not None and not np.all(np.isfinite(point)):
            point = None
        pred: np.ndarray | None = None
        if point is not None:
            pred = self.camera.project(point[None, :])[0]
            if not np.all(np.isfinite(pred)):
                pred, point = None, None
        if pred is None and st.mode == "track" and st.uv is not None:
            gap = min(k - st.last_frame, p.coast_frames) if st.last_frame >= 0 else 0
            pred = np.asarray(st.uv) + np.asarray(st.vel) * gap
        found: _Found | None = None
        cut = False
        ctx = FrameContext()
        if pred is not None:
            st.last_pred = [float(pred[0]), float(pred[1])]
            radius = self._search_radius(pred, point, ctx) if st.misses else None
            found, cut = self._track(prev, curr, pred, point, radius, ctx=ctx)
        else:
            local, coasted = self._reacquire_at(k)
            if local is not None:
                # Lost: look around where it was first (a slow, dark sample stays near), then
                # everywhere (a fast one reappears elsewhere).
                st.last_pred = [float(coasted[0]), float(coasted[1])]
                found, cut = self._track(prev, curr, local, None,
                                         self._search_radius(local, None, ctx), ctx=ctx)
                if found is not None and not self._confirmed(k, found.centre, local):
                    found = None         # wait for it on the next frames (a stray blob)
                if found is not None:
                    st.chains, st.pending = [], []
                    pred = local
            # Long lost (out of view), the global search may run on every n-th frame only: the
            # cross-view pass (refill) recovers the frames between.
            if found is None and (st.misses < p.lost_frames or k % max(p.search_every, 1) == 0):
                found, cut = self._search(prev, curr, ctx)
            if found is None:
                if local is not None:
                    # The occlusion flag follows the coasted position (behind a mount, out of
                    # the image), the background is kept out around the searched region.
                    pred, cut = coasted, False
                    ctx.keep_out = local
        dropped, ghost_back = "", 0
        if found is not None:
            blob = found
            found = self._unless_static(found, ctx, curr)
            dropped, ghost_back = ctx.dropped, ctx.ghost_back
            if dropped == "ghost":
                self._forget_ghost(blob, curr)
        else:
            st.still, st.wall_run = None, 0
        row = self._row(curr, found, cut, pred, point)
        row["dropped"], row["ghost_back"] = dropped, ghost_back
        self._update(k, found, pred, cut, ctx)
        self._update_background(curr, found, pred, ctx)
        return row

    def _forget_ghost(self, ghost: _Found, curr: Frame) -> None:
        """After ``ghost`` (a blob of the running background's ghost) was dropped: put its
        pixels back to the empty tunnel in the running background
        (:meth:`RunningBackground.forget`), so it is not found again on the next frames (the
        background would learn it only over two updates, ~0.7 s, while the body goes on
        unseen). The track's velocity, the ghost's (zero) motion, is not the body's: it is
        cleared. (Looking for the body again in the same frame was tried: it took static
        blobs near the ghost, a changed hatch, for the body, where the next frames' growing
        search finds the body itself.)"""
        st = self.state
        st.still, st.wall_run, st.vel = None, 0, [0.0, 0.0]
        if self.running is None or self._wall is None:
            return
        x0, y0, x1, y1 = ghost.box
        box = (x0 - 2, y0 - 2, x1 + 2, y1 + 2)
        # The ghost's own pixels (and 2 px around), where the frame shows the wall: elsewhere
        # the scene may have changed since insertion (haze, a closed hatch, the body itself),
        # which the running background knows and the pre-insertion copy does not. (The
        # background is kept at the reference LED level, as that copy is.)
        where = self._wall_mask(box, curr)
        blob = np.zeros(where.shape, np.uint8)
        h, w = blob.shape
        pts = np.asarray(ghost.points).astype(int)
        blob[np.clip(pts[:, 1], 0, h - 1), np.clip(pts[:, 0], 0, w - 1)] = 1
        where &= cv2.dilate(blob, np.ones((5, 5), np.uint8)) > 0
        self.running.forget(box, self._wall, where)
        self.backend.set_background(self.running.background)

    def _unless_static(self, found: _Found, ctx: FrameContext, curr: Frame) -> _Found | None:
        """``found``, or None where it is a static change of the scene, not the body (side
        views, ``plume_rules``): its centre has not moved a tenth of the sample size (its
        pixels' noise) for twice ``background_every`` frames (0.67 s at the defaults; the
        running background would have learnt a static change by then, had the tracker not
        kept it out around what it takes for the body). A burning brand is never that still
        in a side view: it tumbles, oscillates about its equilibrium height (a ~4 s period,
        decimetres) and drifts; a patch of smoke or haze the background learnt and the
        tracker now protects, or the flicker of a bright wall where the brand left the
        window, is. Its pixels are then no longer kept out of the background, which learns
        them. Sooner, after ``ghost_frames`` still frames, where the still blob shows the empty
        tunnel as it was lit before insertion (:meth:`_shows_the_wall`): a ghost of the
        running background (it learnt the body where it hovered, and the body has gone), which
        the tracker would otherwise hold at the body's last place while the body moves on.
        Off with ``search_background`` (a sample that never moves, as a test object)."""
        st, p = self.state, self.params
        if not (p.plume_rules and not self._along_flow and p.background_every) or \
                p.search_background:
            return found
        u, v = float(found.centre[0]), float(found.centre[1])
        if st.still is None or float(np.hypot(u - st.still[1], v - st.still[2])) >= 0.1 * (
                self.sample_size * self._ppm(found.centre, None)):
            st.still, st.wall_run = [1.0, u, v], 0
        else:
            st.still[0] += 1.0
        wall = False
        if p.ghost_frames:
            # Counted on every still frame, so the ghost's earlier frames are known when it
            # is recognised (a first frame cannot be a ghost yet: the body may just be there).
            wall = st.still[0] >= 2 and self._shows_the_wall(found, curr)
            st.wall_run = st.wall_run + 1 if wall else 0
        if p.ghost_frames and st.still[0] >= p.ghost_frames and wall:
            ctx.static, ctx.dropped, ctx.ghost_back = True, "ghost", st.wall_run - 1
            return None
        if st.still[0] >= 2 * p.background_every:
            ctx.static, ctx.dropped = True, "static"
            return None
        return found

    def _wall_mask(self, box: tuple[float, float, float, float], curr: Frame) -> np.ndarray:
        """(H, W) bool: inside ``box`` (xmin, ymin, xmax, ymax px), the pixels of ``curr`` that
        show the empty tunnel as lit before insertion (the test of :meth:`_shows_the_wall`)."""
        assert self._wall is not None
        h, w = self._wall.shape[:2]
        out = np.zeros((h, w), bool)
        a, b = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
        c, d = min(int(np.ceil(box[2])) + 1, w), min(int(np.ceil(box[3])) + 1, h)
        if c > a and d > b:
            wall = self._wall[b:d, a:c].astype(np.float32) * np.float32(self._gain(curr))
            diff = np.abs(curr.luma[b:d, a:c].astype(np.float32) - wall)
            out[b:d, a:c] = diff <= self._wall_threshold(wall)
        return out

    def _wall_threshold(self, wall: np.ndarray) -> np.ndarray:
        """The grey levels by which a pixel may differ from the pre-insertion wall ``wall``
        (at the frame's gain) and still show it: the background threshold's floor."""
        p = self.params
        return np.maximum(np.float32(p.background_min_threshold * self.backend.luma_scale),
                          np.float32(p.background_relative) * wall)

    def _shows_the_wall(self, found: _Found, curr: Frame) -> bool:
        """Whether the blob's pixels show the empty tunnel as lit before insertion: fewer than
        ``ghost_fraction`` of them differ from that background (at the frame's LED gain) by more
        than the background threshold's floor (``background_min_threshold`` grey levels, at
        least ``background_relative`` of the wall's level). A body differs from the wall it
        hides (dark char, glowing or lit by its flame: that is why it was found); a ghost of
        the running background is the wall itself."""
        if self._wall is None or not len(found.points):
            return False
        h, w = self._wall.shape[:2]
        pts = np.asarray(found.points)
        u = np.clip(pts[:, 0].astype(int), 0, w - 1)
        v = np.clip(pts[:, 1].astype(int), 0, h - 1)
        wall = self._wall[v, u].astype(np.float32) * np.float32(self._gain(curr))
        diff = np.abs(curr.luma[v, u].astype(np.float32) - wall)
        return float(np.mean(diff > self._wall_threshold(wall))) < self.params.ghost_fraction

    def _search_radius(self, uv: np.ndarray, point: np.ndarray | None,
                       ctx: FrameContext) -> float:
        """Search radius (px) after ``misses`` frames without a detection: grows with the time
        since the last detection (the sample's motion is less known), capped; kept in
        ``ctx.radius`` for the background's keep-out."""
        p = self.params
        size, radius, _, _ = self._sizes(uv, point)
        grown = radius + p.search_growth * size * self.state.misses
        ctx.radius = float(min(max(grown, radius), max(p.max_search_factor * size, radius)))
        return ctx.radius

    def _confirmed(self, k: int, uv: np.ndarray, near: np.ndarray) -> bool:
        """Whether a local re-acquisition at ``uv`` (px, frame ``k``) is confirmed: found on
        ``confirm_frames`` frames in a row (gaps of one frame allowed), each within the normal
        search radius of the one before, as a new track of the global search must be."""
        st = self.state
        radius = self._sizes(near, None)[1]
        last = st.pending[-1] if st.pending else None
        if last is not None and k - last[0] <= 2 and np.hypot(uv[0] - last[1],
                                                                 uv[1] - last[2]) < radius:
            st.pending.append([float(k), float(uv[0]), float(uv[1])])
        else:
            st.pending = [[float(k), float(uv[0]), float(uv[1])]]
        return len(st.pending) >= self.params.confirm_frames

    def _reacquire_at(self, k: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Where to look locally for a lost sample and where it would be by now: its last
        position coasted at its last velocity for ``coast_frames``, searched from the last
        position itself when that lies where the camera cannot see. (None, None) when it was
        never tracked or is lost for ``reacquire_frames``."""
        st, p = self.state, self.params
        if st.mode != "search" or st.uv is None or st.last_frame < 0 or \
                st.misses >= p.reacquire_frames or not p.reacquire_frames:
            return None, None
        coasted = np.asarray(st.uv) + np.asarray(st.vel) * p.coast_frames
        uv = coasted
        if self.vis.code_at(uv[None, :])[0] != VISIBLE:
            uv = np.asarray(st.uv)
        # On odd frames, where it would be after moving on at its last velocity for as long as
        # it has been lost (up to ``reacquire_coast`` frames): a sample that crossed behind a
        # mount comes out on the other side, far from where it went in.
        far = np.asarray(st.uv) + np.asarray(st.vel) * min(st.misses, p.reacquire_coast)
        if st.hidden_loss and k % 2 and self.camera.in_image(far[None, :])[0]:
            uv = far
        return uv, coasted

    def _gain(self, curr: Frame) -> float:
        if self.running is None or not self.params.gain_normalise:
            return 1.0
        return self.running.gain(curr)

    def _update_background(self, curr: Frame, found: _Found | None,
                           pred: np.ndarray | None, ctx: FrameContext) -> None:
        """Fold the frame into the running background, keeping out where the sample is (or may
        be: around the prediction, and the global search's candidates)."""
        rb = self.running
        if rb is None or not self.params.background_every or not rb.due(curr.index):
            return
        boxes = []
        if found is not None:
            # Half a sample size around the body's box: its motion until the next update and
            # the flame's flicker, not so much that a nearby change (the hatch) is never learnt.
            m = 0.5 * self._sizes(found.centre, None)[0]
            x0, y0, x1, y1 = found.box
            boxes.append((x0 - m, y0 - m, x1 + m, y1 + m))
        for g in self._keep_out_ghosts(ctx):
            # A reflection that lingers (the sample hovering) must not be learnt either: the
            # screen would differ from the background where it was, once it moves on.
            r = self._sizes(g, None)[0]
            boxes.append((g[0] - r, g[1] - r, g[0] + r, g[1] + r))
        k = curr.index
        # A static change taken for the body is not kept out: the background learns it.
        centres = [c for c in (pred, ctx.keep_out) if c is not None and not ctx.static]
        centres += [np.asarray(c["uv"][-1]) for c in self.state.chains
                    if k - c["frames"][-1] <= 2]
        for c in centres:
            if np.all(np.isfinite(c)):
                # Where the sample may be: while it is lost, the whole local search region,
                # so a sample the tracker cannot see is not learnt as background.
                r = self._sizes(c, None)[0]
                if found is None and ctx.radius:
                    r = max(r, ctx.radius)
                boxes.append((c[0] - r, c[1] - r, c[0] + r, c[1] + r))
        if rb.update(curr, boxes):
            self.backend.set_background(rb.background)

    def _sizes(self, uv: np.ndarray, point: np.ndarray | None) -> tuple[float, float, float, int]:
        """(size px, search radius px, min blob px, join px) at a pixel."""
        ppm = self._ppm(uv, point)
        size = self.sample_size * ppm
        radius = self.params.radius_px or self.params.radius_factor * size
        min_pix = max(3.0, self.params.min_blob_fraction * self.small_face * ppm * ppm)
        join = max(3, int(round(self.params.join_factor * size)) | 1)
        return size, radius, min_pix, join

    def _candidate_region(self, roi: Roi, pred: np.ndarray, radius: float
                          ) -> np.ndarray:
        """Pixels (h, w) bool of ``roi`` where a candidate may be: within ``radius`` px of
        ``pred`` (the paper's proximity step) and not flickering before insertion."""
        x0, y0, x1, y1 = roi
        allowed = disk_mask(roi, pred, radius)
        if self._quiet is not None:
            allowed &= self._quiet[y0:y1, x0:x1]
        return allowed

    def _candidate_blobs(self, mask: np.ndarray, roi: Roi, curr: Frame, pred: np.ndarray,
                         radius: float, join: int, min_pix: float,
                         ghosts: list[Ghost] | None, allowed: np.ndarray | None = None,
                         curve: bool = False) -> list[Blob]:
        """Blobs of ``mask`` (h, w) bool on ``roi`` among the :meth:`_candidate_region` pixels
        (passed
        in when already computed for this frame), inside the camera's view of the section,
        reflections rejected (``curve``: the ghosts are a depth-unknown curve, which starts at
        the prediction itself: blobs within the merge distance of it are kept)."""
        x0, y0, x1, y1 = roi
        if allowed is None:
            allowed = self._candidate_region(roi, pred, radius)
        blobs = find_blobs(mask & allowed, (x0, y0), join=join, image=curr.luma[y0:y1, x0:x1],
                           min_pixels=int(np.ceil(min_pix)))
        blobs = inside_footprint(blobs, self.vis)
        if ghosts:
            blobs = reject_ghosts(blobs, ghosts, pred, radius=0.75 * radius,
                                  merge_distance=0.5 * radius,
                                  keep_within=0.5 * radius if curve else 0.0)
            if curve:
                blobs = reject_mutual_ghosts(blobs, self.tunnel, self.camera, 0.75 * radius,
                                             0.5 * radius, GHOST_STEP)
        return blobs

    def _background_mask(self, curr: Frame, roi: Roi
                         ) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixels of ``roi`` that differ from the running background: ``(low, high)`` (h, w) bool
        at a threshold and at 1.5 times it (hysteresis: a blob counts only with a core above the
        high one, which a local offset of the background just above the threshold lacks), or
        None without a background.

        The difference ``curr - gain * B`` is first freed of the region's median (the frame's
        global LED gain leaves a local offset of a few grey levels on walls lit differently),
        then thresholded at ``background_noise_k`` robust sigmas of what is left (its median
        absolute value / 0.6745; the sample covers a few per cent of the region), kept between
        ``background_min_threshold`` and ``background_threshold``: a dark glowing or burnt-out
        body on a dark screen differs by only 10-20 grey levels, the noise there by ~2.
        """
        p = self.params
        ceiling = self.backend.background_threshold
        if p.background_noise_k <= 0:
            mask = self.backend.background_roi(curr, roi, self._gain(curr))
            return None if mask is None else (mask, mask)
        bg = self.backend.background
        if bg is None:
            return None
        x0, y0, x1, y1 = roi
        # Cast and scale, then subtract, in one pass each (float32 throughout), into work
        # buffers kept between frames (fresh ROI-sized arrays cost more in page faults).
        b = self._work_buffer(0, (y1 - y0, x1 - x0))
        r = self._work_buffer(1, (y1 - y0, x1 - x0))
        np.multiply(bg[y0:y1, x0:x1], np.float32(self._gain(curr)), out=b, dtype=np.float32)
        np.subtract(curr.luma[y0:y1, x0:x1], b, out=r, dtype=np.float32)
        # Robust level and spread from a sparse sample (the region is ~10^4-10^5 px; a few
        # thousand are plenty for two medians).
        sample = self._work_buffer(2, r[::3, ::3].shape)
        np.copyto(sample, r[::3, ::3])
        r -= np.float32(np.median(sample, overwrite_input=True))
        a = np.abs(r, out=r)                  # in place: the ROI arrays are reused, not copied
        np.copyto(sample, a[::3, ::3])
        sigma = float(np.median(sample, overwrite_input=True)) / 0.6745
        floor = min(p.background_min_threshold * self.backend.luma_scale, ceiling)
        thr = float(np.clip(p.background_noise_k * sigma, floor, ceiling))
        # Bright walls: the LED gain's error and the encoder's noise grow with the level, so
        # a relative term (a dark body differs from a bright wall by far more) is added.
        if p.background_relative > 0:
            thr_map = np.multiply(b, np.float32(p.background_relative), out=b)
            np.maximum(thr_map, np.float32(thr), out=thr_map)
            low = a > thr_map
            thr_map *= np.float32(1.5)
            return low, a > thr_map
        return a > thr, a > 1.5 * thr

    def _background_min_pixels(self, min_pix: float, point: np.ndarray | None) -> float:
        """Fewest pixels (px) of a background-difference blob taken as the body: four times the
        frame difference's minimum (``min_pix``, from the sample file's smallest face), the
        background difference being noisier. Where the other views measured the body
        (``point``, so it is there), no more than half the body's recent whole extent
        (:attr:`TrackState.ref`) when that is smaller: the body shrinks as it burns (L100's
        burnt-out slab, seen edge-on from above, showed 60-100 px against a floor of ~117 px
        and was lost on 45 % of its burnout frames). Without that measurement the floor stays:
        a patch of changed wall kept out of the background beside a body that hovered for a
        long time could pass for a small body once the body is gone."""
        ref = self.state.ref
        low = 4.0 * min_pix
        if point is not None and ref is not None and np.isfinite(ref[2]):
            low = min(low, max(min_pix, 0.5 * float(ref[2])))
        return low

    def _work_buffer(self, slot: int, shape: tuple[int, int]) -> np.ndarray:
        """A float32 array of ``shape`` (h, w), a view of buffer ``slot`` kept between frames
        (grown as the region grows); its contents are whatever the last user left."""
        n = shape[0] * shape[1]
        if len(self._buffers[slot]) < n:
            self._buffers[slot] = np.empty(n, np.float32)
        return self._buffers[slot][:n].reshape(shape)

    def _track(self, prev: Frame, curr: Frame, pred: np.ndarray,
               point: np.ndarray | None, radius: float | None = None, *,
               ctx: FrameContext | None = None) -> tuple[_Found | None, bool]:
        """The sample near the prediction ``pred`` (2,) px (of the 3D estimate ``point`` (3,)
        m when there is one) within ``radius`` px (None: the normal radius): the detection, or
        None, and whether the body is cut where the camera cannot see. ``ctx``: the frame's
        context (a fresh one when None)."""
        ctx = FrameContext() if ctx is None else ctx
        p = self.params
        size, radius0, min_pix, join = self._sizes(pred, point)
        radius = radius0 if radius is None else float(radius)
        roi = dynamic_roi(pred, radius + join, self.camera.image_size)
        if roi is None:
            return None, True
        ghosts = None
        if self.reflections:
            ghosts = self._ghosts_at(pred, point)
            # Thinned for the background's keep-out boxes only when the background is updated.
            ctx.ghosts = ghosts
            ctx.ghost_gap = self._sizes(pred, None)[0] if point is None else 0.0
        diff = self.backend.diff_roi(prev, curr, roi)
        allowed = self._candidate_region(roi, pred, radius)
        blobs = self._candidate_blobs(diff, roi, curr, pred, radius, join, min_pix, ghosts,
                                      allowed, curve=point is None)
        masks = self._background_mask(curr, roi) if p.use_background else None
        if masks is not None and p.background_hysteresis:
            # The speckle of a compressed high-contrast texture has no solid core: it is not
            # chained to the body by the blob grouping's join (F75's top view over the grid).
            kept = hysteresis(masks[0], masks[1], p.core_pixels)
            if p.hysteresis_reach > 0:
                # Near the prediction every pixel is kept, as without the hysteresis: a dim
                # body over a dark texture shows only in fragments, as weak as the speckle
                # (F71's top view); only what lies beyond must have a solid core of its own.
                reach = p.hysteresis_reach * self.diagonal * self._ppm(pred, point) + join
                kept |= masks[0] & disk_mask(roi, pred, reach)
            masks = (kept, masks[1])
        bg = masks[0] if masks is not None else None
        expected = self.large_face * self._ppm(pred, point) ** 2
        bg_blobs: list[Blob] = []
        if masks is not None:
            # The whole body (the running background never learns the sample): a body that
            # barely moves, or a dark one whose frame difference is only noise, still shows.
            bg_blobs = self._candidate_blobs(masks[0], roi, curr, pred, radius, join,
                                             self._background_min_pixels(min_pix, point),
                                             ghosts, allowed, curve=point is None)
            high = masks[1]
            bg_blobs = [b for b in bg_blobs if _core_pixels(b, high, roi) >= max(
                3, 0.1 * b.n_pixels)]
        if p.plume_rules and not self._along_flow:
            # Among the moving blobs only: a static change the running background has not
            # learnt (smoke it learnt, left upstream of the body) would make the body its plume.
            blobs = self._drop_plume_blobs(blobs, pred, point, join)
        from_background = False
        if blobs:
            scores = [blob_score(b, pred, radius, expected) for b in blobs]
            main = blobs[int(np.argmax(scores))]
            if bg_blobs:
                bg_scores = [blob_score(b, pred, radius, expected) for b in bg_blobs]
                best_bg = bg_blobs[int(np.argmax(bg_scores))]
                # A side view's moving blob of a quarter of the smallest face or more, at the
                # predicted body (within half its diagonal), is the body's edges (plume_rules),
                # unless it lies in the plume of the background difference's best: that one
                # (perhaps smoke the running background learnt) does not replace it.
                ppm = self._ppm(pred, point)
                moving_body = p.plume_rules and not self._along_flow and \
                    main.n_pixels >= 0.25 * self.small_face * ppm**2 and \
                    float(np.hypot(*(main.centre - pred))) <= 0.5 * self.diagonal * ppm + join \
                    and not self._in_plume_of(main, best_bg, pred, point)
                if max(bg_scores) > max(scores) and not moving_body and \
                        not _overlap(best_bg.box, main.box, join + 1):
                    # The frame difference's best is noise or an ember beside the body.
                    blobs, scores, from_background = bg_blobs, bg_scores, True
        elif bg_blobs:
            blobs, from_background = bg_blobs, True
            scores = [blob_score(b, pred, radius, expected) for b in blobs]
        if not blobs:
            return None, False
        main = blobs[int(np.argmax(scores))]
        kept = reject_embers(blobs, main, p.ember_fraction)
        if from_background and p.plume_rules and not self._along_flow:
            # The background difference shows the whole body in one blob; another of it
            # nearby is not the body's (a patch of smoke the running background learnt, left
            # upstream of it as it moved on) and would move the upstream edge off the body.
            kept = [main]
        pts = np.concatenate([b.points for b in kept])
        centre, keep = iterative_centroid(pts, main.centre, radius, p.min_radius_factor * size,
                                          p.k_sigma)
        pts = pts[keep]
        box = bounding_box(pts)
        whole = from_background       # pts cover the whole body (and flame), not moving edges
        if bg is not None and not from_background:
            if p.plume_rules:
                ppm = self._ppm(centre, point)
                # Moving pixels fewer than a quarter of the smallest face are a sliver of the
                # body's edges (a slow, dark body), no measure of its extent: no cut is
                # anchored on them.
                moving = pts if len(pts) >= 0.25 * self.small_face * ppm**2 else None
                refined = self._refine(bg_blobs, box, join, self.diagonal * ppm,
                                       self._flow_direction(centre, point), moving)
                if moving is None and refined is not None and \
                        len(refined) > 2.0 * self.largest_view * ppm**2:
                    # Nor is a background blob larger than twice the body's largest view
                    # (the depth unknown, its flame, motion smear) beside such a sliver the
                    # body: the sliver's centre stands.
                    refined = None
            else:
                refined = self._refine(bg_blobs, box, join)
            if refined is not None:
                pts = refined
                centre = pts.mean(axis=0)
                box = bounding_box(pts)
                whole = True
        ctx.centre_spread = None
        ctx.core_box = None
        ctx.centre_cue, ctx.centre_room, ctx.centre_scale = "blob", float("nan"), float("nan")
        if whole and p.flame_correction:
            up = self._flow_direction(centre, point)
            if up is not None:
                centre = self._body_centre(curr, pts, up, ctx)
            elif p.plume_rules and self._along_flow:
                centre = self._core_centre(curr, pts, centre, point, roi, allowed, ctx)
                if ctx.core_box is not None:
                    # The body's box joins the blob's: the running background keeps it out.
                    cb = ctx.core_box
                    box = (min(box[0], cb[0]), min(box[1], cb[1]), max(box[2], cb[2]),
                           max(box[3], cb[3]))
        quality = float(np.clip(max(scores) * (0.7 if from_background else 1.0), 0.0, 1.0))
        size_px = size
        if self.vis.box_visible(box, pad=self.vis.step + 1):
            return self._centre_sd(_Found(centre, box, len(pts), quality, pts), size_px,
                                   ctx), False
        found, cut = self._partial(centre, box, pts, quality, point, ctx=ctx)
        return (self._centre_sd(found, size_px, ctx) if found is not None else None), cut

    def _in_plume_of(self, blob: Blob, source: Blob, pred: np.ndarray,
                     point: np.ndarray | None) -> bool:
        """Whether ``blob`` lies in ``source``'s plume (a side view; ``plume_reach``,
        ``plume_angle``, :func:`~fbtrack.detect.plume.plume_members`)."""
        up = self._flow_direction(pred, point)
        if up is None:
            return False
        ppm = self._ppm(pred, point)
        return bool(plume_members(np.array([source.centre, blob.centre]), [up, None],
                                  0.5 * self.diagonal * ppm,
                                  self.params.plume_reach * self.sample_size * ppm,
                                  self.params.plume_angle)[1])

    def _drop_plume_blobs(self, blobs: list[Blob], pred: np.ndarray, point: np.ndarray | None,
                          join: int) -> list[Blob]:
        """A side view's candidate blobs less those lying in another's plume
        (:func:`~fbtrack.detect.plume.plume_members`, ``plume_reach``, ``plume_angle``): apart
        from it (not within ``join`` px of its box: a flame joined to its body stays with it),
        downstream of it, and no larger than it is over ``ember_fraction`` (a speck upstream
        does not make the body its plume), with the other of at least half the smallest face
        (an ember is not a body). A bright smoke patch above a dim body would otherwise win its
        score."""
        if len(blobs) < 2:
            return blobs
        ppm = self._ppm(pred, point)
        up = self._flow_direction(pred, point)
        if up is None:
            return blobs
        size = self.sample_size * ppm
        min_body = 0.5 * self.small_face * ppm**2
        drop = set()
        for i, b in enumerate(blobs):
            if b.n_pixels < min_body:
                continue
            for j, c in enumerate(blobs):
                if j == i or j in drop or _overlap(c.box, b.box, join + 1) or \
                        c.n_pixels * self.params.ember_fraction > b.n_pixels:
                    continue
                if plume_members(np.array([b.centre, c.centre]), [up, None],
                                 0.5 * self.diagonal * ppm, self.params.plume_reach * size,
                                 self.params.plume_angle)[1]:
                    drop.add(j)
        return [b for k, b in enumerate(blobs) if k not in drop]

    def _centre_sd(self, found: _Found, size_px: float, ctx: FrameContext) -> _Found:
        """``found`` with its centre's 1-sigma (px) set: the spread the body-centre step gave
        (a side view's body under a flame), else a sub-pixel floor (0.5 px and 2 % of the
        sample size: blur, noise and the body's own asymmetry); a cut body, whose centre is
        completed from its seen part, a quarter of the sample size."""
        floor = float(np.hypot(0.5, 0.02 * size_px))
        if found.partial:
            found.sd_along = found.sd_across = float(np.hypot(floor, 0.25 * size_px))
            found.cue = "partial"
            return found
        found.cue, found.room, found.scale = ctx.centre_cue, ctx.centre_room, ctx.centre_scale
        if ctx.centre_spread is not None:
            along, across, flow = ctx.centre_spread
            found.sd_along = float(np.hypot(floor, along))
            found.sd_across = float(np.hypot(floor, across))
            found.flow = flow
        else:
            found.sd_along = found.sd_across = floor
        return found

    def _body_centre(self, curr: Frame, pts: np.ndarray, up: np.ndarray,
                     ctx: FrameContext) -> np.ndarray:
        """The body's centre (2,) px in a whole blob ``pts`` (N, 2) that may include its flame
        (:func:`~fbtrack.detect.filters.flame_free_centre`: the pixels hiding a bright
        background, the blob's waist when it emits, else its mean)."""
        max_half = 0.5 * self.diagonal * float(np.hypot(*up))
        bg = self.backend.background
        if bg is None:
            return body_centre(pts, up, max_half=max_half)
        w, h = self.camera.image_size
        m = 6                                 # a ring of background around the blob
        x0, y0 = max(int(pts[:, 0].min()) - m, 0), max(int(pts[:, 1].min()) - m, 0)
        x1, y1 = min(int(pts[:, 0].max()) + m + 1, w), min(int(pts[:, 1].max()) + m + 1, h)
        roi = (x0, y0, x1, y1)
        b = bg[y0:y1, x0:x1].astype(np.float32) * np.float32(self._gain(curr))
        scale = self.backend.luma_scale
        ppm2 = self._ppm(pts.mean(axis=0), None) ** 2
        # The outline's area bound allows for the depth along the ray being unknown (the px per
        # m is the section's middle), the outline's own width and motion smear: twice the view.
        centre, method = flame_free_centre(
            pts, (x0, y0), curr.luma[y0:y1, x0:x1], b, lambda: curr.bgr(roi)[:, :, 0], up,
            max_half=max_half, min_body_pixels=0.5 * self.small_face * ppm2,
            max_body_pixels=2.0 * self.largest_view * ppm2,
            luma_offset=16.0 if scale < 1.0 else 0.0, luma_scale=scale)
        return self._check_body_centre(centre, method, pts, up, max_half, ctx)

    def _core_centre(self, curr: Frame, pts: np.ndarray, centre: np.ndarray,
                     point: np.ndarray | None, roi: Roi, near: np.ndarray,
                     ctx: FrameContext) -> np.ndarray:
        """The body's centre (2,) px in the top view (the flow along the line of sight: the
        plume rises towards the camera over the body), given the chosen blob ``pts`` (N, 2)
        and its mean ``centre``.

        The blob is the body (its mean kept) unless it is larger than the body with its
        flame can show (``core_area`` times the body's largest view, px^2 at the blob) or holds
        more lit smoke (:func:`~fbtrack.detect.plume.lit_smoke`) than the whole body could show
        (a white, non-burning reference body is as grey, but compact). Then the body is the
        compact warm core (:func:`~fbtrack.detect.plume.warm_core_centre`: glowing char or the
        flame over the body, which smoke cannot give) among ``near`` (h, w) bool, the pixels
        of ``roi`` within the search radius: its centroid, with a spread of a tenth of the
        sample size (the flame over the body sways and leans with the perspective by about
        that much: a 0.15 m flame 0.2 m off the axis seen from 2 m leans 7 mm), and its
        box in ``ctx.core_box``. Where no warm core shows (smoke hides the body), the blob's mean
        with the blob's own RMS radius (at least half the sample size) as its spread: the
        picture cannot place the body better (``ctx.centre_spread``)."""
        ppm2 = self._ppm(centre, point) ** 2
        top = self.params.core_area * self.largest_view * ppm2
        size_px = self.sample_size * float(np.sqrt(ppm2))
        x0, y0, x1, y1 = roi
        pu, pv = pts[:, 0].astype(int) - x0, pts[:, 1].astype(int) - y0
        ok = (pu >= 0) & (pv >= 0) & (pu < x1 - x0) & (pv < y1 - y0)
        blob = np.zeros((y1 - y0, x1 - x0), bool)
        blob[pv[ok], pu[ok]] = True
        bgr = curr.bgr(roi)
        # The wall: the region's pixels away from the blob (the brand's light is a small
        # part of the rest; smoke is as grey as the wall).
        wall = cv2.dilate(blob.view(np.uint8), np.ones((5, 5), np.uint8)) == 0
        warm_blob = warm_pixels(blob, bgr, wall)
        bg = self.backend.background
        if warm_blob is None or bg is None:
            return centre
        b = bg[y0:y1, x0:x1].astype(np.float32) * np.float32(self._gain(curr))
        smoke = lit_smoke(blob, bgr, curr.luma[y0:y1, x0:x1], b, warm_blob, wall,
                          brighter=10.0 * self.backend.luma_scale)
        # Lit smoke counts where there is more of it than the whole body could show: a white
        # (non-burning) reference body is as grey, but compact.
        if smoke < self.largest_view * ppm2 and len(pts) <= top:
            return centre
        # The warm core is looked for over the whole search region, not only among the pixels
        # that differ from the running background: a glowing body that hovered while the
        # track was on its smoke may have been learnt into it.
        warm = warm_pixels(near | blob, bgr, wall)
        core = None if warm is None else warm_core_centre(
            warm, (x0, y0), 0.5 * self.small_face * ppm2, top)
        if core is not None:
            ctx.centre_spread = (0.1 * size_px, 0.1 * size_px, None)
            ctx.core_box = core[1]
            ctx.centre_cue = "core"
            return core[0]
        rms = float(np.sqrt(np.mean(np.sum((pts - centre) ** 2, axis=1))))
        sd = max(rms, 0.5 * size_px)
        ctx.centre_spread = (sd, sd, None)
        ctx.centre_cue = "smoke"
        return centre

    def _check_body_centre(self, centre: np.ndarray, method: str, pts: np.ndarray,
                           up: np.ndarray, max_half: float, ctx: FrameContext) -> np.ndarray:
        """The body cue's ``centre`` checked against the blob's upstream edge and the sample's
        size (:func:`~fbtrack.detect.filters.checked_body_centre`); its spread is kept in
        ``ctx.centre_spread`` for the row's ``u_sd, v_sd``."""
        edge = self._edge_flame if method != "mean" else self._edge_bare
        checked, along, across = checked_body_centre(
            centre, method, pts, up, max_half, edge, self.sample_size,
            keep_cue=self.params.body_model == "waist")
        k = float(np.hypot(*up))
        flow = np.asarray(up, float) / max(k, 1e-12)
        ctx.centre_spread = (along, across, flow)
        ctx.centre_cue = method if np.array_equal(checked, np.asarray(centre, float)) else "edge"
        # The lowest centre any body within the sample's box can have: half its thinnest side,
        # shrunk as it burns (0.6). Not the box's orientation percentile (edge[2]): a thin,
        # twisted strip filling the box has its centre far nearer its edge than a solid box.
        ctx.centre_room = pull_room(checked, pts, up, 0.3 * min(self.dims))
        ctx.centre_scale = k
        return checked

    def _partial(self, centre: np.ndarray, box: tuple[float, float, float, float],
                 pts: np.ndarray, quality: float, point: np.ndarray | None = None, *,
                 ctx: FrameContext | None = None) -> tuple[_Found | None, bool]:
        """A blob cut by a mount, the beam or the image edge: the body goes on behind. Where
        the recent whole body's extent (:attr:`TrackState.ref`) exceeds what is seen on an axis
        cut on one side, the centre moves that way by half the missing extent. If that centre,
        and the farthest the body may reach behind the cut (half its usual extent from the
        measured centre, whatever the box says), are where the camera sees the section and at
        least ``partial_fraction`` of the body's usual pixel count is seen, the frame is a
        (lower-quality) detection; else it is occluded.
        With a 3D estimate ``point`` measured by other views, the frame is occluded when that
        point, or one a tenth of the sample size from it along an axis, is hidden from this
        camera. Where the centre is out of sight, ``ctx.cut_hidden`` is set (``ctx``: the
        frame's context, a fresh one when None)."""
        ctx = FrameContext() if ctx is None else ctx
        ref = self.state.ref
        frac = self.params.partial_fraction
        if ref is None or not frac:
            return None, True
        pad = self.vis.step + 1
        xmin, ymin, xmax, ymax = box
        shift = np.zeros(2)
        def inner(a: float, b: float) -> tuple[float, float]:
            # The side's span without its corners (they belong to the sides across).
            m = 0.5 * (a + b)
            return (a + pad, b - pad) if b - a > 2 * pad else (m, m)

        ix, iy = inner(xmin, xmax), inner(ymin, ymax)
        # Where the body may reach behind the cut, for the occlusion test only: a halo or a
        # flame on the open side widens the box (so the extent says nothing is missing) while
        # the centre sits nearer the cut than half the body's extent (F75 front, frame 389).
        reach = np.zeros(2)
        for axis, (lo, hi) in enumerate(((xmin, xmax), (ymin, ymax))):
            if axis == 0:
                low_cut = not self.vis.box_visible((lo - pad, iy[0], lo, iy[1]))
                high_cut = not self.vis.box_visible((hi, iy[0], hi + pad, iy[1]))
            else:
                low_cut = not self.vis.box_visible((ix[0], lo - pad, ix[1], lo))
                high_cut = not self.vis.box_visible((ix[0], hi, ix[1], hi + pad))
            missing = max(ref[axis] - (hi - lo + 1), 0.0)
            if low_cut and high_cut and missing > 0:
                return None, True            # cut on both sides: the centre is unknown
            if low_cut:
                shift[axis] = -0.5 * missing
                reach[axis] = -max(0.5 * missing, 0.5 * ref[axis] - (centre[axis] - lo))
            elif high_cut:
                shift[axis] = 0.5 * missing
                reach[axis] = max(0.5 * missing, 0.5 * ref[axis] - (hi - centre[axis]))
        seen = len(pts) / max(ref[2], 1.0)
        completed = centre + shift
        if seen < frac:
            return None, True
        # The completion is rough (blur, flame, the body turning): its centre must be visible
        # with a margin (``partial_margin`` sample sizes) towards the cut.
        norm = float(np.hypot(*shift))
        if point is not None:
            # Other views measured the body: it is hidden when that point is, or a tenth of
            # the sample's size from it along any axis (their measurement is not exact).
            probes = point[None, :] + 0.1 * self.sample_size * np.vstack(
                [np.zeros(3), np.eye(3), -np.eye(3)])
            if occluded_points(self.camera, self.tunnel, probes).any():
                ctx.cut_hidden = True
                return None, True
            return _Found(completed, box, len(pts), quality * float(min(seen, 1.0)) * 0.5, pts,
                          partial=True), False
        margin = self.params.partial_margin * self._sizes(centre, None)[0]
        probe = completed + (shift / norm * margin if norm > 0 else 0.0)
        far = float(np.hypot(*reach))
        deep = centre + reach + (reach / far * margin if far > 0 else 0.0)
        if self.vis.code_at(np.stack([completed, probe, deep])).min() != VISIBLE:
            ctx.cut_hidden = self._unseen(completed) or self._unseen(probe) or self._unseen(deep)
            return None, True
        centre = completed
        return _Found(centre, box, len(pts), quality * float(min(seen, 1.0)) * 0.5, pts,
                      partial=True), False

    def _refine(self, bg_blobs: list[Blob], box: tuple[float, ...], join: int,
                reach: float = np.inf, up: np.ndarray | None = None,
                moving: np.ndarray | None = None) -> np.ndarray | None:
        """Pixels of the body from the background difference: the blobs (``bg_blobs``, embers
        and ghosts already removed) that overlap the frame-difference box (grown by ``join``),
        minus embers.

        Where the flow's image direction ``up`` (2,) is known (side views; ``plume_rules``),
        only the pixels that can be the moving body's or its plume's, from the frame
        difference's own pixels ``moving`` (N, 2) px (the moving body's edges): none farther
        upstream than ``join`` px beyond their upstream edge (the brand's flame and smoke go
        downstream) unless all of those lie within ``reach`` px (the body's diagonal) of it and
        within their span across the flow, give or take ``join`` px and a quarter of ``reach``
        (the body's own end, which a dark, slow or hovering body may not show in the frame
        difference), and, where the blobs reach across the flow
        farther than ``reach`` px beyond them, none farther across than ``join`` px beyond
        their extent. What lies beyond is not the brand: a change it left behind (smoke or haze the
        running background learnt, or kept out around the body while the wall around it
        changed) or a wall the smoke veils; it would pull the centre, and the upstream edge
        the side views' centre rests on, off the body."""
        over = [b for b in bg_blobs if _overlap(b.box, box, join + 1)]
        if not over:
            return None
        main = max(over, key=lambda b: b.n_pixels)
        over = reject_embers(over, main, self.params.ember_fraction)
        pts = np.concatenate([b.points for b in over])
        if up is not None and moving is not None and len(moving):
            a = np.asarray(up, float) / max(float(np.hypot(*up)), 1e-12)
            n = np.array([-a[1], a[0]])
            s_pts, t_pts, t_mov = pts @ a, pts @ n, moving @ n
            edge = float(np.quantile(moving @ a, 0.01))
            lo, hi = float(t_mov.min()), float(t_mov.max())
            near = s_pts >= edge - join
            below = ~near
            # Upstream of the moving edges may lie only the body's own end (a dark body's tip,
            # a hovering body whose flame alone flickers): within a diagonal and within the
            # moving pixels' span across the flow (a quarter diagonal of slack: a slow body's
            # frame difference shows only part of its edges). Anything wider is not the body.
            slack = join + 0.25 * reach
            if below.any() and s_pts[below].min() >= edge - reach and \
                    t_pts[below].min() >= lo - slack and t_pts[below].max() <= hi + slack:
                near[:] = True
            if t_pts.min() < lo - reach or t_pts.max() > hi + reach:
                near &= (t_pts >= lo - join) & (t_pts <= hi + join)
            if not near.any():
                return None
            pts = pts[near]
        return pts

    def _search(self, prev: Frame, curr: Frame, ctx: FrameContext
                ) -> tuple[_Found | None, bool]:
        """Global search on block means; a chain of consistent candidates starts a track."""
        st, p = self.state, self.params
        f = self.backend.coarse_factor
        h, w = curr.luma.shape[:2]
        allowed = self._coarse_allowed((h // f, w // f))
        cells = self._search_cells
        mask, joined = self.backend.coarse_diff(prev, curr, cells)
        if self.params.use_background and self.params.search_background:
            # A sample that barely moves still stands out from the background.
            still = self.backend.coarse_background(curr, self._gain(curr), cells)
            if still is not None:
                mask, joined = mask | still[0], joined | still[1]
        mask, joined = mask & allowed, joined & allowed
        centre_img = np.array([self.camera.image_size[0] / 2, self.camera.image_size[1] / 2])
        size, radius, min_pix, _ = self._sizes(centre_img, None)
        cells = (size / f) ** 2
        blobs = find_blobs(mask, grouped=joined)
        luma = curr.luma
        cands = []
        for b in blobs:
            n_full = b.n_pixels * f * f
            if n_full < 4 * min_pix or n_full > self.params.max_blob_factor * self.large_face * \
                    self._ppm(centre_img, None) ** 2:
                continue
            uv = (np.array([b.u, b.v]) + 0.5) * f - 0.5
            cells_uv = (b.points * f + f // 2).astype(int)
            level = float(luma[np.minimum(cells_uv[:, 1], luma.shape[0] - 1),
                               np.minimum(cells_uv[:, 0], luma.shape[1] - 1)].mean())
            cands.append((uv, blob_score(b, None, 1.0, cells * 0.5), level))
        if cands:
            # "Bright": a reflection or a dim patch scores below the brightest candidate.
            top_level = max(c[2] for c in cands)
            cands = [(uv, s * (lv / max(top_level, 1.0)) ** 2, lv) for uv, s, lv in cands]
        if self.reflections and len(cands) > 1:
            cands = self._drop_ghost_candidates(cands, radius)
        if p.plume_rules and not self._along_flow and len(cands) > 1:
            # The brand's flame and smoke lie downstream of it: of two candidates on one line
            # along the flow the upstream one is the body (a bright flame tip or smoke patch
            # above a dim body would otherwise start the track).
            ppm = size / max(self.sample_size, 1e-12)
            drop = plume_members(np.array([c[0] for c in cands]),
                                 [self._flow_direction(c[0], None) for c in cands],
                                 0.5 * self.diagonal * ppm, p.plume_reach * size,
                                 p.plume_angle)
            cands = [c for c, d in zip(cands, drop, strict=True) if not d]
        # Extend chains (gap of at most one frame), start new ones, drop stale ones.
        k = curr.index
        chains = [c for c in st.chains if k - c["frames"][-1] <= 2]
        used = set()
        for c in chains:
            last = np.asarray(c["uv"][-1])
            best, best_d = None, np.inf
            for i, (uv, _, _) in enumerate(cands):
                d = float(np.hypot(*(uv - last)))
                if i not in used and d < radius and d < best_d:
                    best, best_d = i, d
            if best is not None:
                used.add(best)
                c["frames"].append(k)
                c["uv"].append([float(cands[best][0][0]), float(cands[best][0][1])])
                c["score"] = c.get("score", 0.0) + cands[best][1]
        for i, (uv, s, _) in enumerate(cands):
            if i not in used:
                chains.append({"frames": [k], "uv": [[float(uv[0]), float(uv[1])]], "score": s})
        st.chains = chains
        ready = [c for c in chains if len(c["frames"]) >= p.confirm_frames and c["frames"][-1] == k]
        if not ready:
            return None, False
        best = max(ready, key=lambda c: c["score"])
        uv = np.asarray(best["uv"][-1])
        found, cut = self._track(prev, curr, uv, None, ctx=ctx)
        if found is not None:
            n = len(best["frames"])
            first = np.asarray(best["uv"][0])
            st.vel = list(map(float, (uv - first) / max(best["frames"][-1] - best["frames"][0],
                                                           1))) if n > 1 else [0.0, 0.0]
            st.chains = []
        return found, cut

    def _drop_ghost_candidates(self, cands: list[tuple[np.ndarray, float, float]],
                               radius: float) -> list[tuple[np.ndarray, float, float]]:
        """Remove candidates that sit where another, brighter candidate's reflection would be
        (its depth unknown: its ghost curve over the section's heights)."""
        ghost_of = set()
        order = sorted(range(len(cands)), key=lambda i: -cands[i][2])
        for i in order:
            if i in ghost_of:
                continue
            curve = ghost_curve(cands[i][0], self.tunnel, self.camera, GHOST_STEP)
            if not curve:
                continue
            guv = np.array([g.uv for g in curve])
            # The curve starts at the candidate itself where its ray meets a window: the part
            # within the merge distance (as in reject_ghosts) says nothing.
            guv = guv[np.hypot(*(guv - cands[i][0]).T) >= 0.5 * radius]
            if not len(guv):
                continue
            for j in order:
                if j != i and cands[j][2] < cands[i][2] and float(np.min(np.hypot(
                        *(guv - cands[j][0]).T))) < 0.75 * radius:
                    ghost_of.add(j)
        return [c for i, c in enumerate(cands) if i not in ghost_of]

    def _coarse_allowed(self, shape: tuple[int, int]) -> np.ndarray:
        if getattr(self, "_allowed", None) is None or self._allowed.shape != shape:
            allowed = self.vis.resampled(self.backend.coarse_factor, shape)
            if self.noise_mask is not None:
                f = self.backend.coarse_factor
                h, w = shape[0] * f, shape[1] * f
                noisy = self.noise_mask[:h, :w].reshape(shape[0], f, shape[1], f).any(axis=(1, 3))
                allowed &= ~noisy
            self._allowed = allowed
            # The blocks the search reads: the allowed ones' bounding box and one block around
            # it (the 3 x 3 dilation joins across that ring).
            rows, cols = np.nonzero(allowed.any(axis=1))[0], np.nonzero(allowed.any(axis=0))[0]
            self._search_cells = None
            if len(rows):
                self._search_cells = (max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, shape[0]),
                                      max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, shape[1]))
        return self._allowed

    def _unseen(self, uv: np.ndarray) -> bool:
        """Whether a predicted pixel lies where the camera cannot see the sample: hidden (a
        mount, the beam) or off the image; for a camera looking along the flow (the top view,
        which sees the whole section) a prediction outside the section's footprint is a poor
        extrapolation, not an occlusion."""
        code = self.vis.code_at(np.asarray(uv, float)[None, :])[0]
        if code == VISIBLE:
            return False
        if code == OUTSIDE and self._along_flow and self.camera.in_image(
                np.asarray(uv, float)[None, :])[0]:
            return False
        return True

    def _update(self, k: int, found: _Found | None, pred: np.ndarray | None,
                cut: bool, ctx: FrameContext) -> None:
        st, p = self.state, self.params
        if found is not None:
            if st.mode == "track" and st.uv is not None and st.last_frame >= 0:
                gap = max(k - st.last_frame, 1)
                step = (found.centre - np.asarray(st.uv)) / gap
                vel = p.velocity_gain * step + (1 - p.velocity_gain) * np.asarray(st.vel)
                st.vel = [float(vel[0]), float(vel[1])]
            if not found.partial:
                x0, y0, x1, y1 = found.box
                obs = [x1 - x0 + 1, y1 - y0 + 1, float(found.n_pixels)]
                st.ref = obs if st.ref is None else [
                    0.7 * a + 0.3 * b for a, b in zip(st.ref, obs, strict=True)]
            st.hidden_loss = False
            st.mode, st.uv, st.last_frame, st.misses = "track", [float(found.centre[0]), float(
                found.centre[1])], k, 0
            return
        st.misses += 1
        if st.mode == "track":
            hidden = pred is not None and self._unseen(pred)
            # Whether the latest miss was where the camera cannot see (kept into the search when
            # the track is dropped). A cut body alone does not say so: the top view's sample
            # crossing the beam is seen again at once.
            st.hidden_loss = bool(hidden or (cut and (ctx.cut_hidden or (
                st.uv is not None and self._unseen(
                    np.asarray(st.uv) + np.asarray(st.vel) * p.coast_frames)))))
            if st.misses >= p.lost_frames or (hidden and st.misses >= 2):
                st.mode, st.chains = "search", []

    def _row(self, curr: Frame, found: _Found | None, cut: bool, pred: np.ndarray | None,
             point: np.ndarray | None) -> dict[str, Any]:
        row: dict[str, Any] = {"camera": self.camera.name, "frame": curr.index, "pts": curr.pts}
        if found is None:
            if point is not None:
                occluded = bool(occluded_points(self.camera, self.tunnel, point[None, :])[0])
            else:
                ref = pred if pred is not None else (
                    np.asarray(self.state.last_pred) if self.state.last_pred else None)
                occluded = bool(ref is not None and self._unseen(ref))
                occluded |= self.state.mode == "search" and self.state.hidden_loss
            row.update(u_raw=np.nan, v_raw=np.nan, xmin=np.nan, ymin=np.nan,
                       xmax=np.nan, ymax=np.nan, n_pixels=0, quality=0.0,
                       occluded=bool(occluded or cut), u_sd=np.nan, v_sd=np.nan)
            return row
        xmin, ymin, xmax, ymax = found.box
        u_sd, v_sd = _uv_sd(found)
        flow = found.flow if found.flow is not None else (np.nan, np.nan)
        row.update(u_raw=float(found.centre[0]), v_raw=float(found.centre[1]), xmin=xmin,
                   ymin=ymin, xmax=xmax, ymax=ymax, n_pixels=int(found.n_pixels),
                   quality=found.quality, occluded=False, u_sd=u_sd, v_sd=v_sd,
                   centre_cue=found.cue, cue_room=found.room, cue_scale=found.scale,
                   flow_u=float(flow[0]),
                   flow_v=float(flow[1]), sd_along=found.sd_along, sd_across=found.sd_across)
        if self.features is not None:
            row.update(self._colour_features(curr, found))
        return row

    def _colour_features(self, curr: Frame, found: _Found) -> dict[str, float]:
        w, h = self.camera.image_size
        xmin, ymin, xmax, ymax = found.box
        x0, y0 = max(int(xmin), 0), max(int(ymin), 0)
        x1, y1 = min(int(xmax) + 1, w), min(int(ymax) + 1, h)
        crop = curr.bgr((x0, y0, x1, y1))
        mask = np.zeros(crop.shape[:2], bool)
        pu = found.points[:, 0].astype(int) - x0
        pv = found.points[:, 1].astype(int) - y0
        ok = (pu >= 0) & (pv >= 0) & (pu < mask.shape[1]) & (pv < mask.shape[0])
        mask[pv[ok], pu[ok]] = True
        # An empty crop gives NaN features (the phase unknown there); anything else raised is a
        # bug and is not hidden.
        feats = self.features(crop, mask)  # type: ignore[misc]
        return {f"feat_{k}": float(v) for k, v in feats.items()}


# ---------------------------------------------------------------------------------------------
# Block size of the coarse search
# ---------------------------------------------------------------------------------------------
def coarse_factor_for(size_px: float) -> int:
    """Block size (power of two) giving the sample about 8 blocks across, between 1 and 16."""
    f = 1
    while f * 2 <= size_px / 8 and f < 16:
        f *= 2
    return f
