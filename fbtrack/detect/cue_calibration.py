"""The along-flow bias of the inferred body cues, learnt per run, camera and phase (issue 12).

Where a side view's blob holds a flame, the detector places the body by one of several cues
(:func:`~fbtrack.detect.filters.flame_free_centre`, :func:`~fbtrack.detect.filters.
checked_body_centre`): ``"opaque"``, the pixels of the body hiding the bright wall, sees the body
itself; ``"outline"``, ``"waist"``, ``"edge"`` and ``"mean"`` infer it from the shape of a
luminous region, and how a flame looks decides how far downstream of the body they fall. A
renderer's (or a real flame's) look is not known in advance, so their bias is learnt from the
run itself: where both kinds of frame interleave in time, the smooth path of the body ties an
inferred cue to the directly seen body. Over the flaming rows of every side view, the
along-flow coordinate ``s`` (m at the body: px over the px per m along the flow) of every
checked row is fitted as

    s_i = f_camera(t_i) + b_{cue(i)} + e_i,        b_opaque = 0,

``f`` a cubic P-spline in time per camera (knots every ``knot_s`` s, a small second-difference
penalty for gaps), ``b`` one constant per inferred cue shared by the cameras (a flame pulls
every side view alike along the tunnel's z), ``e`` the detector's error (weights from its
stated sd, Huber-reweighted against wrong-blob frames). A cue whose ``b`` is determined (enough
rows of it in cameras that have enough rows of the direct cue, its standard error at most
``max_se_m``) has its along-flow
sd raised to its own scatter about ``f`` and the standard error (never lowered), and its
centres moved back by ``b`` where ``b`` exceeds ``shift_z`` standard errors; one whose ``b`` is
not determined keeps its centres and sds and states, in
``pull_sd`` (px along the flow), half the room a flame had to pull it (``cue_room``,
:func:`~fbtrack.detect.filters.pull_room`): the picture cannot place the body better, and the
estimator widens its position intervals by it (a systematic term beside the fit's).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy.interpolate import BSpline

__all__ = ["DIRECT_CUES", "INFERRED_CUES", "PLUME_PHASES", "CueBias", "calibrate_cues"]

#: Cues that see the body itself (its opaque pixels against the lit wall).
DIRECT_CUES = ("opaque",)
#: Cues that infer the body from the shape of a luminous blob (a flame can pull them).
INFERRED_CUES = ("outline", "waist", "edge", "mean")
#: The phases (as the detector labels them) whose blob can hold something trailing downstream
#: of the body, each learnt on its own: the flame while flaming; while glowing, the smoke of
#: the smouldering char (a smoulder makes more smoke than a flame, and the tunnel's lights
#: show it); and burnout, as the detector's colour rule calls a smoulder too dim or too grey
#: for glowing (the `tuft` look's smouldering fibres under their smoke, a tuning look: the
#: blob's mean 7-17 px downstream of the body, stated at 0.8 px). Where nothing trails, the
#: pass learns no pull and moves nothing.
PLUME_PHASES = ("flaming", "glowing", "burnout")


@dataclass(frozen=True)
class CueBias:
    """One camera's learnt along-flow bias of one cue (px, positive downstream).

    ``rows``: the cue's detections; ``bias_px``, ``se_px``: the fitted offset from the directly
    seen body and its standard error (NaN where not fitted); ``scatter_px``: the robust sd of
    the cue's residuals about the path; ``determined``: whether the bias was fitted with a
    standard error within bounds (else half its pull room is stated as ``pull_sd``);
    ``shifted``: whether the centres were moved back by it (it exceeds ``shift_z`` standard
    errors); ``widened_px``: the median widening of the cue's along-flow sd, or where not
    determined its median ``pull_sd``."""

    camera: str
    cue: str
    rows: int
    bias_px: float
    se_px: float
    scatter_px: float
    determined: bool
    widened_px: float = 0.0
    shifted: bool = False

    def as_dict(self) -> dict[str, object]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def _basis(t: np.ndarray, knot_s: float) -> np.ndarray:
    """Cubic B-spline design matrix (N, M) on knots every ``knot_s`` s over ``t`` (N,) s."""
    lo, hi = float(t.min()), float(t.max())
    n_int = max(int(np.ceil((hi - lo) / knot_s)), 1)
    inner = np.linspace(lo, hi + 1e-9, n_int + 1)
    knots = np.r_[[inner[0]] * 3, inner, [inner[-1]] * 3]
    return BSpline.design_matrix(np.clip(t, lo, hi), knots, 3).toarray()


def _lag1(r: np.ndarray, frames: np.ndarray) -> float:
    """Lag-1 autocorrelation (0..0.9) of residuals ``r`` on consecutive ``frames``."""
    if len(r) < 4:
        return 0.0
    o = np.argsort(frames)
    r, f = r[o], frames[o]
    nxt = np.diff(f) == 1
    if nxt.sum() < 3:
        return 0.0
    a, b = r[:-1][nxt], r[1:][nxt]
    den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
    return float(np.clip(np.sum(a * b) / den, 0.0, 0.9)) if den > 0 else 0.0


def _checked_rows(table: pd.DataFrame, phase: str | None) -> np.ndarray:
    """Indices of a camera's rows placed by a checked body cue, with a flow direction, scale
    and sd, in ``phase`` (where the table has a ``phase`` column; None: every row)."""
    need = {"centre_cue", "flow_u", "flow_v", "sd_along", "cue_scale"}
    if table.empty or not need <= set(table.columns):
        return np.zeros(0, int)
    cue = table["centre_cue"].astype(str).to_numpy()
    ok = np.isin(cue, DIRECT_CUES + INFERRED_CUES)
    if phase is not None and "phase" in table.columns:
        ok &= table["phase"].astype(str).to_numpy() == phase
    for col in ("u_raw", "flow_u", "sd_along", "cue_scale"):
        ok &= np.isfinite(table[col].to_numpy(float))
    return np.flatnonzero(ok)


def calibrate_cues(tables: dict[str, pd.DataFrame], fps: float, phase: str | None = "flaming",
                   knot_s: float = 0.4, min_rows: int = 4, max_se_m: float = 0.01,
                   shift_z: float = 3.0, huber_k: float = 2.0
                   ) -> tuple[dict[str, pd.DataFrame], list[CueBias]]:
    """Learn and apply the side views' cue biases (module docstring), jointly over cameras.

    ``tables``: per camera its rows (``frame``, ``u_raw``, ``v_raw``, ``centre_cue``,
    ``flow_u``, ``flow_v`` (unit image direction of tunnel +z), ``cue_scale`` (px per m along
    it), ``sd_along``, ``sd_across``, ``cue_room`` px); ``fps`` frames per s. A flame pulls
    the cues of every side view alike along the tunnel's z, so the biases are one per cue in
    metres, shared by the cameras, each camera with its own path ``f`` (px over scale: m).
    Returns the tables with ``u_raw, v_raw`` moved along the flow by each determined cue's bias
    and ``sd_along``, ``u_sd``, ``v_sd`` widened, and the biases (``bias_px``, ``se_px``,
    ``scatter_px`` at the cameras' median scale, one entry per camera and cue), with a
    ``pull_sd`` column (px along the flow: the unlearnt pull's 1-sigma, 0 where none, NaN
    without a detection) on the cameras it touched. Only rows of
    ``phase`` (None: all) and of the checked cues are used and changed: the top view's, cut
    bodies' and other phases' rows are left as they are (and their ``pull_sd``, where a pass
    over another phase stated it). Each phase is its own pass (:data:`PLUME_PHASES`): what
    trails downstream of the body differs, a flame while flaming and the smoke of smouldering
    char after it, and pulls the cues by its own amount.
    """
    parts = []
    for cam, tab in tables.items():
        idx = _checked_rows(tab, phase)
        if not len(idx):
            continue
        k = tab["cue_scale"].to_numpy(float)[idx]
        fu, fv = tab["flow_u"].to_numpy(float)[idx], tab["flow_v"].to_numpy(float)[idx]
        s = tab["u_raw"].to_numpy(float)[idx] * fu + tab["v_raw"].to_numpy(float)[idx] * fv
        parts.append(dict(cam=cam, idx=idx, k=k, fu=fu, fv=fv, s=s / k,
                          sd=np.maximum(tab["sd_along"].to_numpy(float)[idx], 0.1) / k,
                          frames=tab["frame"].to_numpy(float)[idx],
                          cue=tab["centre_cue"].astype(str).to_numpy()[idx]))
    if not parts:
        return tables, []
    cue = np.concatenate([p["cue"] for p in parts])
    s = np.concatenate([p["s"] for p in parts])
    sd = np.concatenate([p["sd"] for p in parts])
    frames = np.concatenate([p["frames"] for p in parts])
    which = np.concatenate([np.full(len(p["s"]), j) for j, p in enumerate(parts)])
    direct = np.isin(cue, DIRECT_CUES)
    # A cue's bias is learnt only from cameras where the body itself is seen too (each camera
    # has its own path f): rows of it in a camera without direct rows tie it to nothing but
    # the other inferred cues there, and a chain through them (one row of another cue in a
    # camera that sees the body) would decide it on that one row, with a small standard error.
    tied = np.zeros(len(cue), bool)
    for j in np.unique(which):
        if (direct & (which == j)).sum() >= min_rows:
            tied |= which == j
    fitted = [c for c in INFERRED_CUES if ((cue == c) & tied).sum() >= min_rows] \
        if direct.sum() >= min_rows else []
    biases: dict[str, tuple[float, float, float]] = {}
    if fitted:
        blocks, pens = [], []
        for j, p in enumerate(parts):
            t = p["frames"] / float(fps)
            B = _basis(t, knot_s) if t.max() > t.min() else np.ones((len(t), 1))
            full = np.zeros((len(s), B.shape[1]))
            full[which == j] = B
            blocks.append(full)
            m_j = B.shape[1]
            pens.append(np.diff(np.eye(m_j), 2, axis=0) if m_j > 2 else np.zeros((0, m_j)))
        m = sum(b.shape[1] for b in blocks)
        X = np.hstack(blocks + [np.stack([(cue == c).astype(float) for c in fitted], axis=1)])
        D = np.zeros((sum(q.shape[0] for q in pens), X.shape[1]))
        r0 = c0 = 0
        for q in pens:
            D[r0:r0 + q.shape[0], c0:c0 + q.shape[1]] = q
            r0, c0 = r0 + q.shape[0], c0 + q.shape[1]
        # A light smoothness penalty: enough to bridge gaps, not to flatten the motion.
        P = 1e-2 * float(np.median(1.0 / sd**2)) * (D.T @ D)
        w = 1.0 / sd**2
        for _ in range(6):
            A = X.T @ (w[:, None] * X) + P
            beta = np.linalg.solve(A, X.T @ (w * s))
            z = np.abs(s - X @ beta) / sd
            w = np.where(z <= huber_k, 1.0, huber_k / np.maximum(z, 1e-12)) / sd**2
        r = s - X @ beta
        cov = np.linalg.inv(A)
        keep = np.abs(r / sd) <= 3 * huber_k
        chi2 = float(np.sum((r[keep] / sd[keep]) ** 2)) / max(int(keep.sum()) - X.shape[1], 1)
        for j, c in enumerate(fitted):
            sel = cue == c
            # Errors of one cue persist over frames (a flame leaning): fewer independent rows.
            rho = max(_lag1(r[sel & (which == q)], frames[sel & (which == q)])
                      for q in np.unique(which[sel]))
            se = float(np.sqrt(cov[m + j, m + j] * max(chi2, 1.0) * (1 + rho) / (1 - rho)))
            res = r[sel]
            scatter = float(1.4826 * np.median(np.abs(res - np.median(res))))
            biases[c] = (float(beta[m + j]), se, scatter)
    report: list[CueBias] = []
    out = dict(tables)
    for p in parts:
        tab = tables[p["cam"]].copy()
        k, c, sd_m = p["k"], p["cue"], p["sd"]
        s_new, sd_new = p["s"].copy(), sd_m.copy()
        pull = np.zeros(len(sd_m))
        k_med = float(np.median(k))
        for name in INFERRED_CUES:
            sel = c == name
            if not sel.any():
                continue
            b, se, scatter = biases.get(name, (np.nan, np.nan, np.nan))
            if np.isfinite(se) and se <= max_se_m:
                z = abs(b) / max(se, 1e-9)
                if z > shift_z:           # a pull the run shows: move the centres back
                    s_new[sel] -= b
                    extra = np.hypot(scatter, se)
                elif z > 2.0:             # likely, not sure: keep them, say it in the sd
                    extra = float(np.sqrt(scatter**2 + se**2 + b**2))
                else:                     # no pull shown
                    extra = np.hypot(scatter, se)
                sd_new[sel] = np.maximum(sd_m[sel], extra)
                report.append(CueBias(p["cam"], name, int(sel.sum()), b * k_med, se * k_med,
                                      scatter * k_med, True, float(np.median(
                                          sd_new[sel] - sd_m[sel]) * k_med),
                                      bool(z > shift_z)))
            else:
                room = np.nan_to_num(tab["cue_room"].to_numpy(float)[p["idx"]][sel], nan=0.0) \
                    if "cue_room" in tab.columns else np.zeros(int(sel.sum()))
                # Not learnt: a systematic term beside the fit's (``pull_sd``), not a looser
                # fit: widening the centre offset's prior lets the dynamics, not the
                # detections, hold z, and spoils the path where the cue was right.
                pull[sel] = 0.5 * room / k[sel]
                report.append(CueBias(p["cam"], name, int(sel.sum()), b * k_med, se * k_med,
                                      scatter * k_med, False,
                                      float(np.median(pull[sel]) * k_med)))
        idx, fu, fv = p["idx"], p["fu"], p["fv"]
        shift = (s_new - p["s"]) * k
        sd_px = sd_new * k
        u = tab["u_raw"].to_numpy(float).copy()
        v = tab["v_raw"].to_numpy(float).copy()
        u[idx] += shift * fu
        v[idx] += shift * fv
        tab["u_raw"], tab["v_raw"] = u, v
        along = tab["sd_along"].to_numpy(float).copy()
        along[idx] = sd_px
        tab["sd_along"] = along
        across = tab["sd_across"].to_numpy(float)[idx] if "sd_across" in tab.columns else sd_px
        across = np.where(np.isfinite(across), across, sd_px)
        # u_sd, v_sd: the square roots of sd_along^2 f f^T + sd_across^2 g g^T's diagonal.
        usd = tab["u_sd"].to_numpy(float).copy()
        vsd = tab["v_sd"].to_numpy(float).copy()
        usd[idx] = np.sqrt(sd_px**2 * fu**2 + across**2 * fv**2)
        vsd[idx] = np.sqrt(sd_px**2 * fv**2 + across**2 * fu**2)
        tab["u_sd"], tab["v_sd"] = usd, vsd
        col = np.where(np.isfinite(tab["u_raw"].to_numpy(float)), 0.0, np.nan)
        if "pull_sd" in tab.columns:     # another phase's pass stated some: keep them
            prev = tab["pull_sd"].to_numpy(float)
            col = np.where(np.isfinite(prev), prev, col)
        col[idx] = pull * k
        tab["pull_sd"] = col
        out[p["cam"]] = tab
    return out, report
