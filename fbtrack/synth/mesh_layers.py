"""A quad-mesh brand drawn into layers: the shared renderer of the ``ribbon`` and ``quill`` looks.

:func:`mesh_layers` projects a body's quads (its mesh in the tunnel frame) and its flame's
samples through the camera, fills the quads far to near on a supersampled box (an OpenCV
polygon fill with each quad inset by half a sample, so the coverage is unbiased and neighbours
meet), averages down to pixels, hides the flame samples behind the body by a depth test, splats
the rest and blurs them by the flame's thickness, and motion-blurs the layers over the
exposure. What differs between the looks (back-face culling, the flame's blur widths, the
supersampling budget, a glare margin) comes in as arguments (:class:`MeshStyle`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MeshStyle", "area2", "inset_quads", "mesh_layers", "motion_blur", "padded_roi",
           "splat"]


@dataclass(frozen=True)
class MeshStyle:
    """A look's drawing constants: the flame's blur (1-sigma, m at the body) far from the body
    (``sig_hi_m``) and at its base (``sig_low_m``), and the supersampled box's largest side in
    samples (``sample_budget``)."""

    sig_hi_m: float
    sig_low_m: float
    sample_budget: int



def padded_roi(pts: np.ndarray, pad: int, frame_shape: tuple[int, int]
               ) -> tuple[int, int, int, int] | None:
    """The region (x0, y0, x1, y1) px, ends exclusive, holding the pixels ``pts`` (N, 2) (u, v)
    grown by ``pad`` px and clipped to a frame of ``frame_shape`` (h, w); None where empty."""
    h, w = frame_shape
    x0 = max(0, int(np.floor(pts[:, 0].min())) - pad)
    y0 = max(0, int(np.floor(pts[:, 1].min())) - pad)
    x1 = min(w, int(np.ceil(pts[:, 0].max())) + pad + 1)
    y1 = min(h, int(np.ceil(pts[:, 1].max())) + pad + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1

def mesh_layers(cam, quads: np.ndarray, flame_pts: np.ndarray, position: np.ndarray,
                velocity: np.ndarray, exposure: float, quad_rgb: np.ndarray,
                quad_emit: np.ndarray, flame_rgb: np.ndarray, flame_low: np.ndarray, ss: int,
                frame_shape: tuple[int, int], style: MeshStyle,
                facing: np.ndarray | None = None, pad_extra: int = 0
                ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                           np.ndarray] | None:
    """The body's coverage (rh, rw), its reflected light and the emitted light (rh, rw, 3) BGR
    on a pixel box (x0, y0, x1, y1) (``pad_extra`` px more all round), motion-blurred; None
    when nothing is seen.

    ``cam`` the camera; ``quads`` (Q, 4, 3) m and ``flame_pts`` (N, 3) m in the tunnel frame
    (mirrored already for a reflection); ``position`` (3,) m the body's centre and
    ``velocity`` (3,) m/s, for the scale and the motion over ``exposure`` s; ``quad_rgb``,
    ``quad_emit`` (Q, 3) RGB per quad, ``flame_rgb`` (N, 3) RGB and ``flame_low`` (N,) bool
    (a sample at the flame's base) per flame sample; ``ss`` the frame's supersampling;
    ``facing`` (Q,) bool: the quads that face the camera (None: all drawn, painter's order).
    """
    import cv2

    allp = np.concatenate([quads.reshape(-1, 3), flame_pts])
    uv = cam.project(allp)
    dep = cam.depth(allp)
    nq = len(quads)
    uvq = uv[:4 * nq].reshape(nq, 4, 2)
    dq = dep[:4 * nq].reshape(nq, 4).mean(axis=1)
    ok = np.all(np.isfinite(uvq), axis=(1, 2)) & (dq > 0)
    if facing is not None:
        ok &= facing
    uvf, df = uv[4 * nq:], dep[4 * nq:]
    okf = np.all(np.isfinite(uvf), axis=1) & (df > 0)
    pos = np.asarray(position, float)
    vel = np.asarray(velocity, float)
    k_px = cam.pixels_per_metre(pos)
    a = cam.project(np.array([pos - 0.5 * exposure * vel, pos + 0.5 * exposure * vel]))
    motion = a[1] - a[0] if np.all(np.isfinite(a)) else np.zeros(2)
    sig_hi = max(style.sig_hi_m * k_px, 0.6)
    pad = int(np.ceil(3 * sig_hi + abs(motion).max())) + 3 + int(pad_extra)
    pts = [uvq[ok].reshape(-1, 2), uvf[okf]]
    pts = np.concatenate(pts) if any(len(x) for x in pts) else np.zeros((0, 2))
    if len(pts) == 0:
        return None
    roi = padded_roi(pts, pad, frame_shape)
    if roi is None:
        return None
    x0, y0, x1, y1 = roi
    rw, rh = x1 - x0, y1 - y0
    cov = np.zeros((rh, rw), np.float32)
    refl = np.zeros((rh, rw, 3), np.float32)
    emit = np.zeros((rh, rw, 3), np.float32)
    depth = np.full((rh, rw), np.inf)
    order = np.nonzero(ok)[0]
    if len(order):
        q_uv = uvq[order].reshape(-1, 2)
        inside = ((q_uv[:, 0].max() >= x0 - 1) & (q_uv[:, 0].min() <= x1)
                  & (q_uv[:, 1].max() >= y0 - 1) & (q_uv[:, 1].min() <= y1))
        if not inside:
            order = order[:0]              # the body is off the image: its flame only
    if len(order):
        # The body on its own supersampled box: at least 8 x 8 samples per pixel, since
        # the polygon fill grows every quad by half a sample all round (1/16 px at 8).
        q_uv = uvq[order].reshape(-1, 2)
        bx0 = max(x0, int(np.floor(q_uv[:, 0].min())) - 1)
        by0 = max(y0, int(np.floor(q_uv[:, 1].min())) - 1)
        bx1 = min(x1, int(np.ceil(q_uv[:, 0].max())) + 2)
        by1 = min(y1, int(np.ceil(q_uv[:, 1].max())) + 2)
        bw, bh = max(bx1 - bx0, 1), max(by1 - by0, 1)
        bx1, by1 = bx0 + bw, by0 + bh
        if bx1 > x1 or by1 > y1:
            bx0, by0 = min(bx0, x1 - bw), min(by0, y1 - bh)
        bss = int(max(1, min(max(ss, 8), style.sample_budget // max(bw, bh, 1))))
        W, H = bw * bss, bh * bss
        ids = np.full((H, W), -1.0, np.float32)
        shift = 4
        boff = np.array([bx0 - 0.5, by0 - 0.5])
        order = order[np.argsort(-dq[order], kind="stable")]       # far to near
        # OpenCV's fill takes every sample its edges touch (half a sample all round): inset
        # each quad by that much, so that the coverage is unbiased and neighbours meet.
        raw = (uvq[order] - boff) * bss - 0.5
        inset = inset_quads(raw, 0.5)
        # A quad thinner than one sample would turn inside out: it is filled as it is.
        flipped = area2(raw) * area2(inset) <= 0
        inset[flipped] = raw[flipped]
        fixed = np.rint(inset * (1 << shift)).astype(np.int32)
        for q, quad in zip(order, fixed, strict=True):
            cv2.fillConvexPoly(ids, quad, float(q), cv2.LINE_8, shift)
        idx = ids.astype(np.int64)
        hit = idx >= 0
        safe = np.where(hit, idx, 0)

        def down(img: np.ndarray) -> np.ndarray:
            return img.reshape(bh, bss, bw, bss, *img.shape[2:]).mean(axis=(1, 3))

        sl = (slice(by0 - y0, by1 - y0), slice(bx0 - x0, bx1 - x0))
        cov[sl] = down(hit.astype(np.float32))
        refl[sl] = down(np.where(hit[..., None], quad_rgb[safe], 0.0))[..., ::-1]
        emit[sl] = down(np.where(hit[..., None], quad_emit[safe], 0.0))[..., ::-1]
        # Depth per pixel for the flame's occlusion: the nearest quad seen in it.
        dep_ss = np.where(hit, dq[safe], np.inf)
        depth[sl] = dep_ss.reshape(bh, bss, bw, bss).min(axis=(1, 3))
    if okf.any():
        # The flame's samples hidden behind the body (depth test at the sample's pixel, where
        # the body covers most of it) are dropped; the rest splat bilinearly and blur by the
        # flame's thickness (sharper at its base).
        iu = np.clip(np.rint(uvf[okf] - [x0, y0]).astype(int), [0, 0], [rw - 1, rh - 1])
        behind = ((df[okf] > depth[iu[:, 1], iu[:, 0]] + 0.002)
                  & (cov[iu[:, 1], iu[:, 0]] > 0.5))
        power = flame_rgb[okf][:, ::-1] * (k_px * k_px)
        low = flame_low[okf]
        for band, sig in ((low, max(style.sig_low_m * k_px, 0.5)), (~low, sig_hi)):
            sel = band & ~behind
            if not sel.any():
                continue
            canvas = splat((uvf[okf][sel] - [x0, y0]), power[sel], rw, rh)
            emit += cv2.GaussianBlur(canvas, (0, 0), sig)
    layers = np.concatenate([cov[..., None], refl, emit], axis=2)
    layers = motion_blur(layers, motion)
    return (x0, y0, x1, y1), layers[..., 0], layers[..., 1:4], layers[..., 4:7]


def inset_quads(quads: np.ndarray, delta: float) -> np.ndarray:
    """Quads (Q, 4, 2) moved inwards by ``delta`` along each edge's normal (vertices along the
    bisectors; degenerate quads untouched)."""
    p = np.asarray(quads, float)
    nxt = np.roll(p, -1, axis=1)
    e = nxt - p                                               # edge k: p[k] -> p[k + 1]
    area2 = np.sum(p[..., 0] * nxt[..., 1] - nxt[..., 0] * p[..., 1], axis=1)
    length = np.maximum(np.hypot(e[..., 0], e[..., 1]), 1e-12)[..., None]
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1) / length
    n = np.where((area2 > 0)[:, None, None], -n, n)           # inwards
    n_prev = np.roll(n, 1, axis=1)                            # edge k - 1 ends at p[k]
    denom = 1.0 + np.sum(n * n_prev, axis=-1, keepdims=True)
    shift = delta * (n + n_prev) / np.maximum(denom, 0.2)
    return np.where((np.abs(area2) > 1e-6)[:, None, None], p + shift, p)


def area2(quads: np.ndarray) -> np.ndarray:
    """Twice the signed areas (Q,) of quads (Q, 4, 2)."""
    nxt = np.roll(quads, -1, axis=1)
    return np.sum(quads[..., 0] * nxt[..., 1] - nxt[..., 0] * quads[..., 1], axis=1)


def splat(uv: np.ndarray, values: np.ndarray, w: int, h: int) -> np.ndarray:
    """Bilinear splat of ``values`` (N, C) at pixel positions uv (N, 2) (relative to the
    canvas) onto a canvas (h, w, C) float32 (their sum is conserved inside it)."""
    out = np.zeros((h, w, values.shape[1]), np.float32)
    x0 = np.floor(uv[:, 0]).astype(int)
    y0 = np.floor(uv[:, 1]).astype(int)
    fx, fy = uv[:, 0] - x0, uv[:, 1] - y0
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xx, yy = x0 + dx, y0 + dy
        inside = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        np.add.at(out, (yy[inside], xx[inside]), (values[inside] * wt[inside, None]))
    return out



def splat_points(cam, pts: np.ndarray, power: np.ndarray, size: tuple[int, int],
                 aperture: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
    """Point emitters (embers, sparks, glowing fibres' samples) as the camera sees them: the
    points ``pts`` (N, 3) m in the tunnel frame, each giving ``power`` (N, 3) or (3,) RGB at
    1 px per m (scaled by the camera's px per m squared at their mean), are projected and
    bilinearly splatted (:func:`splat`) into the pixel box that holds them (3 px margin), blurred
    by 0.6 px and shaded by the lens ``aperture`` (H, W). Returns ``((x0, y0, x1, y1), canvas)``
    (canvas (y1 - y0, x1 - x0, 3) float32, BGR) or None where no point lands in front of the
    camera and inside the ``size`` (w, h) picture."""
    import cv2

    w, h = size
    uv = cam.project(pts)
    dep = cam.depth(pts)
    ok = np.all(np.isfinite(uv), axis=1) & (dep > 0)
    if not ok.any():
        return None
    k_px = cam.pixels_per_metre(pts[ok].mean(axis=0))
    uvk = uv[ok]
    bx0, by0 = max(0, int(uvk[:, 0].min()) - 3), max(0, int(uvk[:, 1].min()) - 3)
    bx1, by1 = min(w, int(uvk[:, 0].max()) + 4), min(h, int(uvk[:, 1].max()) + 4)
    if bx1 <= bx0 or by1 <= by0:
        return None
    rgb = np.broadcast_to(np.asarray(power), (len(pts), 3))[ok]
    canvas = splat(uvk - [bx0, by0], rgb[:, ::-1] * k_px * k_px, bx1 - bx0, by1 - by0)
    canvas = cv2.GaussianBlur(canvas, (0, 0), 0.6)
    canvas *= aperture[by0:by1, bx0:bx1, None]
    return (bx0, by0, bx1, by1), canvas

def motion_blur(img: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Average of ``img`` (h, w, C) over a global-shutter exposure: a line kernel along the
    image motion (du, dv) px over the exposure."""
    import cv2

    from fbtrack.synth.blur import line_kernel

    du, dv = (float(x) for x in motion)
    ker = line_kernel(du, dv)
    if ker is None:
        return img
    chans = [cv2.filter2D(np.ascontiguousarray(img[..., k]), -1, ker,
                          borderType=cv2.BORDER_CONSTANT) for k in range(img.shape[2])]
    return np.stack(chans, axis=2)
