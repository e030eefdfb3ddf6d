"""Body shapes the twin draws that are more than a box: a curled bark strip as flat facets
(used by :mod:`fbtrack.synth.appearance` and :mod:`fbtrack.synth.flames_soot`; body frame:
x along the strip's length, y across it, z through its thickness; m), and the long, thin,
twisted stringybark strip of the ``ribbon`` appearance (:func:`strip_surface`; its length
along body x, its curl and twist spanning the box's y and z), and the rolled bark quill of the
``quill`` appearance (:func:`quill_surface`: a hollow tube along body x), and the thick,
rounded bark or wood chunk of the ``lifted`` appearance (:func:`chunk_mesh`: a closed mesh
filling the box), and the porous clump of stringybark fibres of the ``tuft`` appearance
(:func:`tuft_fibres`: fibre centrelines filling the box), and the flat, cupped, furrowed plate
of box or ironbark outer bark of the ``plate`` appearance (:func:`plate_mesh`: a closed mesh
filling the box's L and W), and the charred, tapering eucalypt twig of the held-out ``twig``
appearance (:func:`twig_mesh`: a closed mesh filling the box, with its char's cracks)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["ChunkMesh", "PlateMesh", "StripSurface", "TuftFibres", "TwigMesh", "bark_facets",
           "chunk_mesh", "chunk_points", "plate_mesh", "plate_points", "quill_points",
           "quill_surface", "strip_points", "strip_surface", "tuft_fibres", "tuft_points",
           "twig_mesh", "twig_points"]


def bark_facets(dims: np.ndarray, k: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A curled bark strip in its bounding box ``dims`` (L, W, D) (3,) m as ``k`` thin flat
    facets: a strip of length L along body x, its width curled across body y into a circular
    arc of chord W and sagitta D minus the thickness (the thickness is 0.3 D, at least 2 mm).

    Returns facet centres (k, 3) and rotations (k, 3, 3) facet -> body, with the arc's centroid
    (the strip's centre of mass) at the origin, and the facets' dims (3,) m.
    """
    L, W, D = (float(x) for x in dims)
    thick = min(max(0.3 * D, 0.002), 0.9 * D)
    sag = max(D - thick, 1e-4)
    radius = (0.25 * W * W + sag * sag) / (2.0 * sag)
    alpha = float(np.arcsin(min(0.5 * W / radius, 1.0)))
    phi = (np.arange(k) + 0.5) / k * 2 * alpha - alpha
    zbar = radius * np.sin(alpha) / alpha                 # the arc's centroid from its centre
    centres = np.stack([np.zeros(k), radius * np.sin(phi), radius * np.cos(phi) - zbar], 1)
    tang = np.stack([np.zeros(k), np.cos(phi), -np.sin(phi)], 1)
    norm = np.stack([np.zeros(k), np.sin(phi), np.cos(phi)], 1)
    ex = np.tile([1.0, 0.0, 0.0], (k, 1))
    rots = np.stack([ex, tang, norm], axis=2)             # columns: facet axes in the body
    seg = 2 * alpha * radius / k * 1.08                   # slight overlap: no gaps
    return centres, rots, np.array([L, seg, thick])


# ---------------------------------------------------------------------------------------------
# The stringybark strip (the ``ribbon`` appearance)
# ---------------------------------------------------------------------------------------------
#: Grid of the strip's mid-surface: points along its length and across its width.
STRIP_N_LENGTH, STRIP_N_WIDTH = 41, 9


@dataclass(frozen=True)
class StripSurface:
    """A long, thin, curled and twisted stringybark strip in its bounding box (body frame, m).

    ``mid`` (n_l, n_w, 3): the mid-surface on the grid of ``s`` (n_l,) in [-1, 1] along the
    length (body x) and ``w`` (n_w,) in [-1, 1] across the width; ``normal`` (n_l, n_w, 3) unit
    normals of the mid-surface; ``along`` and ``across`` (n_l, n_w, 3) unit tangents along s and
    w; ``thickness`` m (the two faces lie at +-thickness/2 along the normal). The strip's area
    centroid (its centre of mass: uniform thickness and density) is the origin.
    """

    s: np.ndarray
    w: np.ndarray
    mid: np.ndarray
    normal: np.ndarray
    along: np.ndarray
    across: np.ndarray
    thickness: float

    def shell(self) -> np.ndarray:
        """The two faces' grid points (2, n_l, n_w, 3): [0] at +normal, [1] at -normal."""
        off = 0.5 * self.thickness * self.normal
        return np.stack([self.mid + off, self.mid - off])


def _strip_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"strip:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


@lru_cache(maxsize=64)
def _unit_strip(ratios: tuple[float, float]) -> StripSurface:
    """The strip of length 1 for box proportions (W / L, D / L): drawn from a seed of the
    proportions (constant as the body shrinks self-similarly), so that the renderer and the
    truth's silhouette build the same strip."""
    wr, dr = ratios
    rng = np.random.default_rng([_strip_seed(ratios), 1207])
    n_l, n_w = STRIP_N_LENGTH, STRIP_N_WIDTH
    s = np.linspace(-1.0, 1.0, n_l)
    w = np.linspace(-1.0, 1.0, n_w)
    # Ribbon bark sheds in strips 4-8 times longer than wide (Hall et al. 2015's "ribbon"
    # samples), 2-4 mm thick, curling and twisting as they dry and char.
    aspect = float(rng.uniform(4.5, 7.5))
    half_w = 0.5 / aspect
    thick = float(np.clip(rng.uniform(0.02, 0.035), 0.0, 0.35 * dr))
    # Twist about the length (90-180 degrees end to end), a sideways S-curve and a bow.
    theta = float(rng.uniform(0, np.pi)) + float(rng.choice([-1, 1])) * rng.uniform(0.8, 1.6) * s
    side = np.sin(np.pi * float(rng.uniform(0.5, 0.9)) * s + float(rng.uniform(-0.4, 0.4)))
    bow = s * s + float(rng.uniform(-0.25, 0.25)) * s**3
    # The width tapers and frays towards the torn ends.
    taper = 1.0 - 0.45 * np.clip((np.abs(s) - 0.7) / 0.3, 0.0, 1.0) ** 2
    fray = 1.0 + 0.06 * np.sin(7.3 * s + rng.uniform(0, 2 * np.pi))
    hw = (half_w * taper * fray)[:, None]
    cup = float(rng.uniform(0.1, 0.2)) * (2 * half_w)         # cupped across the width
    ew = np.stack([np.zeros(n_l), np.cos(theta), np.sin(theta)], axis=1)[:, None, :]
    en = np.stack([np.zeros(n_l), -np.sin(theta), np.cos(theta)], axis=1)[:, None, :]
    centre = np.stack([0.5 * s, side, bow], axis=1)[:, None, :]
    # Centre line first at unit amplitude; the sideways and bow amplitudes are then set so
    # that the strip (with its thickness) fills the box's W and D.
    ww = w[None, :, None]
    flat = hw[..., None] * ww * ew + cup * (w[None, :, None] ** 2 - 1.0 / 3.0) * en

    def build(a_y: float, a_z: float) -> tuple[np.ndarray, ...]:
        mid = flat + centre * np.array([1.0, a_y, a_z])
        d_s = np.gradient(mid, s, axis=0)
        d_w = np.gradient(mid, w, axis=1)
        nrm = np.cross(d_s, d_w)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        return mid, nrm, d_s, d_w

    def extent(a_y: float, a_z: float, axis: int) -> float:
        mid, nrm, _, _ = build(a_y, a_z)
        faces = np.concatenate([mid + 0.5 * thick * nrm, mid - 0.5 * thick * nrm])
        return float(np.ptp(faces[..., axis]))

    a_y = _solve_amplitude(lambda a: extent(a, 0.0, 1), wr)
    a_z = _solve_amplitude(lambda a: extent(a_y, a, 2), dr)
    mid, nrm, d_s, d_w = build(a_y, a_z)
    along = d_s / np.linalg.norm(d_s, axis=-1, keepdims=True)
    across = d_w / np.linalg.norm(d_w, axis=-1, keepdims=True)
    # The area centroid (the centre of mass) at the origin.
    mid = mid - _surface_centroid(mid)
    return StripSurface(s, w, mid, nrm, along, across, thick)


def _solve_amplitude(extent, target: float) -> float:
    """The amplitude a >= 0 at which ``extent(a)`` (increasing) reaches ``target`` (bisection;
    0 when the strip alone already spans it)."""
    if extent(0.0) >= target:
        return 0.0
    lo, hi = 0.0, 1.0
    while extent(hi) < target:
        hi *= 2.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if extent(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def _surface_centroid(grid: np.ndarray) -> np.ndarray:
    """Area centroid (3,) of a gridded surface (n, m, 3), from its triangles."""
    a, b = grid[:-1, :-1], grid[1:, :-1]
    c, d = grid[1:, 1:], grid[:-1, 1:]
    tri = [(a, b, c), (a, c, d)]
    area = [0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=-1) for p, q, r in tri]
    cent = [(p + q + r) / 3.0 for p, q, r in tri]
    total = sum(float(x.sum()) for x in area)
    return sum((x[..., None] * c).sum(axis=(0, 1)) for x, c in zip(area, cent, strict=True)
               ) / total


def strip_surface(dims: np.ndarray) -> StripSurface:
    """The stringybark strip of the body of bounding box ``dims`` (L, W, D) (3,) m (see
    :class:`StripSurface`): its length L along body x; the box's W and D are spanned by its
    curl, twist and bow (with its thickness). Built for the proportions and scaled by L."""
    L, W, D = (float(x) for x in dims)
    unit = _unit_strip((round(W / L, 6), round(D / L, 6)))
    return StripSurface(unit.s, unit.w, unit.mid * L, unit.normal, unit.along, unit.across,
                        unit.thickness * L)


def strip_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the strip's two faces: the convex hull of their
    projections is the hull of the strip's silhouette."""
    pts = strip_surface(dims).shell().reshape(-1, 3)
    return np.asarray(position, float) + pts @ np.asarray(R, float).T


# ---------------------------------------------------------------------------------------------
# The bark quill (the ``quill`` appearance)
# ---------------------------------------------------------------------------------------------
#: Grid of the quill's mid-surface: points along its axis and round its roll.
QUILL_N_LENGTH, QUILL_N_ROLL = 31, 33


def _quill_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"quill:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


def _smooth_walk(rng: np.random.Generator, n: int, amp: float, k: int = 4) -> np.ndarray:
    """A smooth random profile (n,) of amplitude about ``amp``: a few random harmonics."""
    x = np.linspace(0.0, 1.0, n)
    out = np.zeros(n)
    for m in range(1, k + 1):
        out += rng.normal() / m * np.sin(np.pi * m * x + rng.uniform(0, 2 * np.pi))
    return amp * out / max(float(np.abs(out).max()), 1e-9)


@lru_cache(maxsize=64)
def _unit_quill(ratios: tuple[float, float]) -> StripSurface:
    """The quill of length 1 for box proportions (W / L, D / L), drawn from a seed of the
    proportions (so that the renderer and the truth's silhouette build the same quill)."""
    wr, dr = ratios
    rng = np.random.default_rng([_quill_seed(ratios), 2718])
    n_l, n_w = QUILL_N_LENGTH, QUILL_N_ROLL
    s = np.linspace(-1.0, 1.0, n_l)
    w = np.linspace(-1.0, 1.0, n_w)
    # Bark that dries and chars faster on its outer face rolls into a quill: a hollow,
    # partly closed tube, rolled 250-340 degrees (a slit along it), slightly spiral (the inner
    # lip tucked in), flattened to an ellipse, tapering towards one end, its axis bowed.
    roll = float(rng.uniform(4.4, 5.9))
    gap_at = float(rng.uniform(0, 2 * np.pi))
    start = gap_at + 0.5 * (2 * np.pi - roll)
    # The slit's lips are torn and ragged along the length (+-0.12 rad).
    lip0 = start + _smooth_walk(rng, n_l, 0.12)
    lip1 = start + roll + _smooth_walk(rng, n_l, 0.12)
    frac = 0.5 * (w + 1.0)
    phi = lip0[:, None] + frac[None, :] * (lip1 - lip0)[:, None]           # (n_l, n_w)
    spiral = 1.0 - float(rng.uniform(0.0, 0.15)) * frac[None, :]
    taper = 1.0 - float(rng.uniform(0.0, 0.2)) * 0.5 * (s + 1.0)
    bow = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03)])
    # Torn ends: the end of every strand of the roll lies at its own place (jagged, up to
    # 14 % of the length in), and at least one strand reaches each end of the box.
    tear_lo = np.abs(_smooth_walk(rng, n_w, 0.07, 6)) + rng.uniform(0, 0.07, n_w)
    tear_hi = np.abs(_smooth_walk(rng, n_w, 0.07, 6)) + rng.uniform(0, 0.07, n_w)
    x_lo = -0.5 + (tear_lo - tear_lo.min())
    x_hi = 0.5 - (tear_hi - tear_hi.min())
    x = x_lo[None, :] + 0.5 * (s[:, None] + 1.0) * (x_hi - x_lo)[None, :]
    thick = float(np.clip(rng.uniform(0.025, 0.045), 0.0, 0.3 * min(wr, dr)))
    ring = (spiral * taper[:, None])

    def build(a_y: float, a_z: float) -> tuple[np.ndarray, np.ndarray]:
        sx = x / 0.5
        mid = np.stack([x, a_y * ring * np.cos(phi) + bow[0] * (sx * sx - 1 / 3),
                        a_z * ring * np.sin(phi) + bow[1] * (sx * sx - 1 / 3)], axis=-1)
        d_s = np.gradient(mid, s, axis=0)
        d_w = np.gradient(mid, w, axis=1)
        nrm = np.cross(d_s, d_w)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        # The +normal face is the outer (convex) face: away from the roll's axis.
        radial = mid.copy()
        radial[..., 0] = 0.0
        if float(np.sum(nrm * radial)) < 0:
            nrm = -nrm
        return mid, nrm

    def extent(a_y: float, a_z: float, axis: int) -> float:
        mid, nrm = build(a_y, a_z)
        faces = np.concatenate([mid + 0.5 * thick * nrm, mid - 0.5 * thick * nrm])
        return float(np.ptp(faces[..., axis]))

    a_z = 0.5 * dr
    a_y = _solve_amplitude(lambda a: extent(a, a_z, 1), wr)
    for _ in range(2):
        a_z = _solve_amplitude(lambda a, ay=a_y: extent(ay, a, 2), dr)
        a_y = _solve_amplitude(lambda a, az=a_z: extent(a, az, 1), wr)
    mid, nrm = build(a_y, a_z)
    d_s = np.gradient(mid, s, axis=0)
    d_w = np.gradient(mid, w, axis=1)
    along = d_s / np.linalg.norm(d_s, axis=-1, keepdims=True)
    across = d_w / np.linalg.norm(d_w, axis=-1, keepdims=True)
    mid = mid - _surface_centroid(mid)
    return StripSurface(s, w, mid, nrm, along, across, thick)


def quill_surface(dims: np.ndarray) -> StripSurface:
    """The bark quill of the body of bounding box ``dims`` (L, W, D) (3,) m: a partly rolled
    hollow tube of bark along body x (length L, torn ends), its elliptical roll spanning W and
    D with its wall thickness; ``w`` runs round the roll from one lip of its slit to the other
    and the +normal face is the outer one (see :class:`StripSurface`; its area centroid, the
    centre of mass, is the origin). Built for the proportions and scaled by L."""
    L, W, D = (float(x) for x in dims)
    unit = _unit_quill((round(W / L, 6), round(D / L, 6)))
    return StripSurface(unit.s, unit.w, unit.mid * L, unit.normal, unit.along, unit.across,
                        unit.thickness * L)


def quill_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the quill's two faces: the convex hull of their
    projections is the hull of its silhouette."""
    pts = quill_surface(dims).shell().reshape(-1, 3)
    return np.asarray(position, float) + pts @ np.asarray(R, float).T


# ---------------------------------------------------------------------------------------------
# The bark or wood chunk (the ``lifted`` appearance)
# ---------------------------------------------------------------------------------------------
#: Quads along each edge of each of the six faces of the chunk's cube-sphere mesh.
CHUNK_N = 8


@dataclass(frozen=True)
class ChunkMesh:
    """A thick, irregular, rounded chunk of bark or wood as a closed quad mesh (body frame, m).

    ``points`` (P, 3) vertices; ``quads`` (Q, 4) vertex indices, wound so that
    ``(p1 - p0) x (p2 - p0)`` points outwards; ``normals`` (Q, 3) outward unit normals;
    ``centres`` (Q, 3) quad centres; ``dirs`` (Q, 3) unit directions of the quad centres from
    the chunk's middle (a texture coordinate that does not change as the chunk shrinks);
    ``edge`` (Q,) 0..1: how near the quad lies to an edge or corner of the rounded box
    (1 on a corner). The chunk's volume centroid (its centre of mass: uniform density) is
    the origin and its bounding box is the body's (L, W, D).
    """

    points: np.ndarray
    quads: np.ndarray
    normals: np.ndarray
    centres: np.ndarray
    dirs: np.ndarray
    edge: np.ndarray


def _chunk_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"chunk:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


def _cube_sphere(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The cube-sphere grid: unit directions (6 (n+1)^2, 3) of each face's (n+1) x (n+1)
    vertices (equal-angle spacing), quads (6 n^2, 4), each quad's face coordinates (a, b) in
    [-1, 1] of its centre (6 n^2, 2) and its cube face (6 n^2,)."""
    g = np.tan(0.25 * np.pi * np.linspace(-1.0, 1.0, n + 1))
    A, B = np.meshgrid(g, g, indexing="ij")
    dirs, quads, ab, face = [], [], [], []
    gc = np.linspace(-1.0, 1.0, n + 1)
    ac = 0.5 * (gc[:-1] + gc[1:])
    Ac, Bc = np.meshgrid(ac, ac, indexing="ij")
    for k, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]):
        u, v = [i for i in range(3) if i != axis]
        c = np.zeros(A.shape + (3,))
        c[..., axis], c[..., u], c[..., v] = sign, A, B
        base = k * (n + 1) ** 2
        dirs.append((c / np.linalg.norm(c, axis=-1, keepdims=True)).reshape(-1, 3))
        gi, gj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        idx = base + gi.ravel() * (n + 1) + gj.ravel()
        quads.append(np.stack([idx, idx + n + 1, idx + n + 2, idx + 1], axis=1))
        ab.append(np.stack([Ac.ravel(), Bc.ravel()], axis=1))
        face.append(np.full(n * n, k))
    return np.concatenate(dirs), np.concatenate(quads), np.concatenate(ab), np.concatenate(face)


def _mesh_volume_centroid(points: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Volume centroid (3,) of a closed, outward-wound quad mesh (each quad as two
    triangles, each triangle with the origin a signed tetrahedron)."""
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return (vol[:, None] * (a + b + c) / 4.0).sum(axis=0) / vol.sum()


@lru_cache(maxsize=64)
def _unit_chunk(ratios: tuple[float, float]) -> ChunkMesh:
    """The chunk of length 1 for box proportions (W / L, D / L), drawn from a seed of the
    proportions (so that the renderer and the truth's silhouette build the same chunk)."""
    wr, dr = ratios
    rng = np.random.default_rng([_chunk_seed(ratios), 4099])
    d, quads, ab, _ = _cube_sphere(CHUNK_N)
    # A rounded box (a superellipsoid of exponent 2.6-3.6: a chunk broken from a plate of
    # stringybark or a charred twig section, its edges worn round by the burning).
    p = float(rng.uniform(2.6, 3.6))
    half = np.array([0.5, 0.5 * wr, 0.5 * dr])
    q = d / half
    r = np.sum(np.abs(q) ** p, axis=1) ** (-1.0 / p)
    # Seeded surface bumps (lumps and hollows of the bark's surface, +-9 %) and two or three
    # broken faces (flat cuts where a piece split off).
    for _ in range(12):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        width = rng.uniform(0.25, 0.6)
        r *= 1.0 + rng.uniform(-0.09, 0.09) * np.exp(-(1.0 - d @ c) / (0.5 * width * width))
    x = d * r[:, None]
    for _ in range(int(rng.integers(2, 4))):
        n_cut = rng.normal(size=3)
        n_cut /= np.linalg.norm(n_cut)
        reach = float((x @ n_cut).max())
        plane = reach * rng.uniform(0.82, 0.93)
        over = x @ n_cut - plane
        x = x - np.clip(over, 0.0, None)[:, None] * n_cut
    # Fill the box exactly (the run's L, W, D), then the centre of mass at the origin.
    x = x * (np.array([1.0, wr, dr]) / np.ptp(x, axis=0))
    # Wind every quad outwards (its vertices' cross product along the direction out).
    p0, p1, p2 = x[quads[:, 0]], x[quads[:, 1]], x[quads[:, 2]]
    out = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), x[quads].mean(axis=1))
    quads = np.where((out < 0)[:, None], quads[:, ::-1], quads)
    x = x - _mesh_volume_centroid(x, quads)
    cen = x[quads].mean(axis=1)
    nrm = np.cross(x[quads[:, 2]] - x[quads[:, 0]], x[quads[:, 3]] - x[quads[:, 1]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    dq = d[quads].mean(axis=1)
    dq /= np.linalg.norm(dq, axis=1, keepdims=True)
    edge = np.clip((np.abs(ab).max(axis=1) - 0.55) / 0.45, 0.0, 1.0)
    edge = np.clip(edge + 0.5 * np.clip((np.abs(ab).min(axis=1) - 0.55) / 0.45, 0, 1), 0, 1)
    return ChunkMesh(x, quads, nrm, cen, dq, edge)


def chunk_mesh(dims: np.ndarray) -> ChunkMesh:
    """The chunk of the body of bounding box ``dims`` (L, W, D) (3,) m (see
    :class:`ChunkMesh`): built for the proportions and scaled by L."""
    L, W, D = (float(x) for x in dims)
    unit = _unit_chunk((round(W / L, 6), round(D / L, 6)))
    return ChunkMesh(unit.points * L, unit.quads, unit.normals, unit.centres * L, unit.dirs,
                     unit.edge)


def chunk_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the chunk's vertices: the convex hull of their
    projections is the hull of its silhouette."""
    return np.asarray(position, float) + chunk_mesh(dims).points @ np.asarray(R, float).T


# ---------------------------------------------------------------------------------------------
# The fibrous stringybark tuft (the ``tuft`` appearance)
# ---------------------------------------------------------------------------------------------
#: Segments along every fibre of the tuft.
TUFT_SEGMENTS = 12


@dataclass(frozen=True)
class TuftFibres:
    """A porous clump of stringybark fibres (body frame, m): bundled strands along body x (the
    grain) that split into 3-5 diverging sub-bundles towards the frayed end, and loose fibres
    that leave the clump and protrude from it.

    ``points`` (F, S + 1, 3): each fibre's centreline (S = :data:`TUFT_SEGMENTS` straight
    segments); ``radius`` (F,) m its drawn radius; ``density`` (F,) kg/m^3 its seeded material
    density, so that its linear density is ``density pi radius^2`` (kg/m); ``loose`` (F,) bool:
    a loose, protruding fibre; ``root`` +1 or -1: the end of body x where the strands are bound
    together (the end torn from the tree). The centrelines fill the body's box exactly
    (``np.ptp(points, axis=(0, 1))`` is (L, W, D)) and the fibres' centre of mass
    (:meth:`centre_of_mass`) is the origin.
    """

    points: np.ndarray
    radius: np.ndarray
    density: np.ndarray
    loose: np.ndarray
    root: float

    def segment_mass(self) -> np.ndarray:
        """Mass (F, S) of every segment (kg, up to the drawn fibres' standing for bundles: only
        its distribution matters): linear density times length."""
        length = np.linalg.norm(np.diff(self.points, axis=1), axis=-1)
        return (self.density * np.pi * self.radius**2)[:, None] * length

    def centre_of_mass(self) -> np.ndarray:
        """The fibres' centre of mass (3,) m (each segment uniform: its mass at its midpoint)."""
        mass = self.segment_mass()
        mid = 0.5 * (self.points[:, 1:] + self.points[:, :-1])
        return (mass[..., None] * mid).sum(axis=(0, 1)) / mass.sum()


def _tuft_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"tuft:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


@lru_cache(maxsize=64)
def _unit_tuft(ratios: tuple[float, float]) -> TuftFibres:
    """The tuft of length 1 for box proportions (W / L, D / L), drawn from a seed of the
    proportions (so that the renderer and the truth's silhouette build the same tuft)."""
    wr, dr = ratios
    rng = np.random.default_rng([_tuft_seed(ratios), 6007])
    n_seg = TUFT_SEGMENTS
    tau = np.linspace(0.0, 1.0, n_seg + 1)
    half = np.array([0.5 * wr, 0.5 * dr])
    # Sub-bundles: bound together at the root (x = -0.5 before the flip), splitting apart
    # towards the frayed end along their own directions (y, z), each with a gentle wander.
    n_b = int(rng.integers(3, 6))
    ang0 = rng.uniform(0, 2 * np.pi)
    b_dir = ang0 + 2 * np.pi * (np.arange(n_b) + rng.uniform(-0.25, 0.25, n_b)) / n_b
    b_spread = rng.uniform(0.45, 0.9, n_b)
    b_radius = rng.uniform(0.22, 0.4, n_b)
    b_share = rng.dirichlet(np.full(n_b, 3.0))

    def bundle_centre(k: int, x: np.ndarray) -> np.ndarray:
        f = np.clip(x + 0.5, 0.0, 1.0) ** 1.5
        c = b_spread[k] * f[:, None] * np.array([np.cos(b_dir[k]), np.sin(b_dir[k])])
        return c * half

    fibres, radius, density, loose = [], [], [], []
    n_main = 96
    counts = np.maximum(1, np.round(b_share * n_main).astype(int))
    for k, n_k in enumerate(counts):
        for _ in range(int(n_k)):
            # Strands start near the root (bound there, so the clump is densest there) and end
            # at their own length: 0.5-1 of the tuft.
            x_a = -0.5 + 0.25 * rng.uniform() ** 2
            x_b = min(0.5, x_a + rng.uniform(0.5, 1.05))
            x = x_a + (x_b - x_a) * tau
            # Stringybark's strands interweave (a criss-cross net): each wanders round its
            # bundle and across it along its length.
            rho = np.sqrt(rng.uniform(0, 1, 2))
            rho = rho[0] + (rho[1] - rho[0]) * tau
            phi = rng.uniform(0, 2 * np.pi) + rng.uniform(-3.0, 3.0) * tau
            widen = 0.55 + 0.7 * np.clip(x + 0.5, 0, 1)
            off = (b_radius[k] * widen * rho)[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
            wander = 0.06 * np.stack([_smooth_walk(rng, n_seg + 1, 1.0, 3),
                                      _smooth_walk(rng, n_seg + 1, 1.0, 3)], 1)
            yz = bundle_centre(k, x) + (off + wander) * half
            fibres.append(np.column_stack([x, yz]))
            radius.append(rng.uniform(0.0035, 0.0085))
            density.append(rng.uniform(350.0, 650.0))
            loose.append(False)
    # Loose fibres: leave a strand somewhere along it and protrude out of the clump (0.05-0.15
    # of the length, up to ~0.4 of the clump's half-width beyond it), curling.
    n_loose = int(rng.integers(22, 34))
    for _ in range(n_loose):
        host = fibres[int(rng.integers(0, len(fibres)))]
        start = host[int(rng.integers(2, n_seg - 1))]
        q0 = start[1:] / half                              # cross-section coordinates
        out = np.array([rng.uniform(-0.5, 0.8), *(rng.normal(size=2) + 1.2 * q0
                                                   / max(np.linalg.norm(q0), 1e-6))])
        out /= np.linalg.norm(out)
        length = rng.uniform(0.05, 0.15)
        curl = rng.normal(size=3) * 0.3 * length
        step = length * tau[:, None] * out[None, :] + np.sin(np.pi * tau)[:, None] * curl
        # Across the grain the reach is in units of the box's half-sizes (x 4: a 0.1 reach is
        # 0.4 of the half-width).
        step[:, 1:] *= 4.0 * half
        fibres.append(start[None, :] + step)
        radius.append(rng.uniform(0.0015, 0.003))
        density.append(rng.uniform(350.0, 650.0))
        loose.append(True)
    pts = np.array(fibres)
    # Fill the box exactly (centrelines), flip the root to a seeded end, centre of mass at 0.
    lo, span = pts.min(axis=(0, 1)), np.ptp(pts, axis=(0, 1))
    pts = (pts - lo) / span * np.array([1.0, wr, dr])
    root = float(rng.choice([-1.0, 1.0]))
    pts[..., 0] = -root * (pts[..., 0] - 0.5)          # the root (built at -0.5) at root / 2
    tuft = TuftFibres(pts, np.array(radius), np.array(density), np.array(loose), root)
    return TuftFibres(pts - tuft.centre_of_mass(), tuft.radius, tuft.density, tuft.loose,
                      root)


def tuft_fibres(dims: np.ndarray) -> TuftFibres:
    """The fibrous tuft of the body of bounding box ``dims`` (L, W, D) (3,) m (see
    :class:`TuftFibres`): built for the proportions and scaled by L."""
    L, W, D = (float(x) for x in dims)
    unit = _unit_tuft((round(W / L, 6), round(D / L, 6)))
    return TuftFibres(unit.points * L, unit.radius * L, unit.density, unit.loose, unit.root)


def tuft_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the tuft's fibre centrelines: the convex hull of
    their projections is the hull of its silhouette."""
    pts = tuft_fibres(dims).points.reshape(-1, 3)
    return np.asarray(position, float) + pts @ np.asarray(R, float).T


# ---------------------------------------------------------------------------------------------
# The platy box / ironbark piece (the ``plate`` appearance)
# ---------------------------------------------------------------------------------------------
#: The plate's polar face grid: points round its outline and rings from its middle to the
#: outline (each face has PLATE_N_AROUND x PLATE_N_RINGS quads, the rim PLATE_N_AROUND).
PLATE_N_AROUND, PLATE_N_RINGS = 64, 7
#: Face codes of :attr:`PlateMesh.face`: the smooth inner face (+z), the furrowed outer face
#: (-z), the broken edge (rim).
PLATE_INNER, PLATE_OUTER, PLATE_RIM = 0, 1, 2


@dataclass(frozen=True)
class PlateMesh:
    """A flat, rigid, slightly cupped plate of box or ironbark outer bark as a closed quad mesh
    (body frame, m): a rough, notched outline in the body's x-y plane (length L along x, width W
    along y), a thickness along z of 0.1-0.2 L, cupped across its width so that its smooth,
    lighter inner face (+z) is concave and its outer face (-z), convex, carries deep furrows
    along the length.

    ``points`` (P, 3) vertices; ``quads`` (Q, 4) vertex indices wound so that
    ``(p2 - p0) x (p3 - p1)`` points outwards; ``normals`` (Q, 3) outward unit normals;
    ``centres`` (Q, 3) quad centres; ``face`` (Q,) :data:`PLATE_INNER`, :data:`PLATE_OUTER` or
    :data:`PLATE_RIM`; ``edge_dist`` (Q,) m: distance of each quad's centre from the outline in
    the plate's plane (0 on the rim); ``angle`` (Q,) rad: the direction of the quad's centre
    about the plate's middle (0 along +x); ``furrow`` (Q,) 0..1: how deep in a furrow the quad
    lies (the outer face; 0 elsewhere); ``rim`` (B, 3) the outline at mid-thickness (counter-
    clockwise seen from +z) and ``rim_normal`` (B, 3) its outward unit normals in the plate's
    plane; ``thickness`` m at the middle. The plate's volume centroid (its centre of mass:
    uniform density) is the origin; its bounding box spans the body's L and W exactly and at
    most its D (the cupping is capped, see :func:`plate_mesh`).
    """

    points: np.ndarray
    quads: np.ndarray
    normals: np.ndarray
    centres: np.ndarray
    face: np.ndarray
    edge_dist: np.ndarray
    angle: np.ndarray
    furrow: np.ndarray
    rim: np.ndarray
    rim_normal: np.ndarray
    thickness: float


def _plate_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"plate:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


def _plate_outline(rng: np.random.Generator, wr: float):
    """The plate's outline radius R(alpha) (a function of angle, unit length) drawn from
    ``rng``: an ellipse of axes 1 x ``wr``, made irregular by a few low harmonics, rough by many
    small ones, notched (3-6 V-shaped notches) and cut straight on 1-2 sides (broken edges);
    ``radius(alpha, detail=False)``: the ellipse with its low harmonics only."""
    irr = float(rng.uniform(0.3, 1.0))
    low = [(m, irr * rng.normal(0.0, 0.06 / m**0.7), rng.uniform(0, 2 * np.pi))
           for m in range(2, 7)]
    rough = [(m, rng.normal(0.0, 0.012 / np.sqrt(m / 8.0)), rng.uniform(0, 2 * np.pi))
             for m in range(8, 25)]
    notches = [(rng.uniform(0, 2 * np.pi), rng.uniform(0.05, 0.16), rng.uniform(0.08, 0.16))
               for _ in range(int(rng.integers(3, 7)))]
    cuts = [(rng.uniform(0, 2 * np.pi), rng.uniform(0.84, 0.95))
            for _ in range(int(rng.integers(1, 3)))]

    def radius(a: np.ndarray, detail: bool = True) -> np.ndarray:
        a = np.asarray(a, float)
        r = 1.0 / np.sqrt((np.cos(a) / 0.5) ** 2 + (np.sin(a) / (0.5 * wr)) ** 2)
        f = np.ones_like(a)
        for m, c, ph in low + (rough if detail else []):
            f = f + c * np.cos(m * a + ph)
        if not detail:
            return r * f
        for a0, depth, half in notches:
            d = np.abs(np.angle(np.exp(1j * (a - a0))))
            f = f * (1.0 - depth * np.clip(1.0 - d / half, 0.0, 1.0) ** 1.5)
        r = r * f
        for a0, reach in cuts:
            r0 = float(1.0 / np.sqrt((np.cos(a0) / 0.5) ** 2 + (np.sin(a0) / (0.5 * wr)) ** 2))
            c = np.cos(a - a0)
            lim = np.where(c > 1e-3, reach * r0 / np.maximum(c, 1e-3), np.inf)
            r = np.minimum(r, lim)
        return r

    return radius


@lru_cache(maxsize=64)
def _unit_plate(ratios: tuple[float, float]) -> PlateMesh:
    """The plate of length 1 for box proportions (W / L, D / L), drawn from a seed of the
    proportions (so that the renderer and the truth's silhouette build the same plate)."""
    wr, dr = ratios
    rng = np.random.default_rng([_plate_seed(ratios), 3571])
    n_a, n_r = PLATE_N_AROUND, PLATE_N_RINGS
    radius = _plate_outline(rng, wr)
    # A polar face grid: the middle, then rings (denser towards the edge) of n_a points along
    # rays; each point's radius follows the outline's in its direction, its detail (notches,
    # cuts, roughness) fading into the face as rho^2 from the smooth outline (low harmonics
    # only), and the radius grows along every ray, so no quad folds over.
    ang = 2 * np.pi * np.arange(n_a) / n_a
    rings = (np.arange(1, n_r + 1) / n_r) ** 0.75
    r_out, r_smooth = radius(ang), radius(ang, detail=False)
    r_eff = r_smooth[None] + (r_out - r_smooth)[None] * rings[:, None] ** 2       # (n_r, n_a)
    reach = rings[:, None] * r_eff
    for k in range(n_r - 2, -1, -1):         # behind a deep notch or cut: inside the next ring
        reach[k] = np.minimum(reach[k], reach[k + 1] * rings[k] / rings[k + 1])
    rho = np.concatenate([[0.0], np.repeat(rings, n_a)])
    x = np.concatenate([[0.0], (reach * np.cos(ang)[None]).ravel()])
    y = np.concatenate([[0.0], (reach * np.sin(ang)[None]).ravel()])
    # Fill L and W exactly.
    x = (x - 0.5 * (x.max() + x.min())) / np.ptp(x)
    y = (y - 0.5 * (y.max() + y.min())) / np.ptp(y) * wr
    # Thick, rigid bark: 0.1-0.2 of the length (0.55 of the box's depth), thinner towards the
    # worn edge; deep furrows along the grain on the outer face (4-7 across, 30-45 % of the
    # thickness deep), wandering a little and flattening out at the edge.
    t0 = float(np.clip(0.55 * dr, 0.1, 0.2))
    thick = t0 * (1.0 - 0.2 * rho**4)
    n_f = int(rng.integers(4, 8))
    period = wr / n_f
    wander = 0.25 * period * np.sin(2 * np.pi * (x * rng.uniform(0.6, 1.4)) + rng.uniform(0, 6.3))
    groove = np.clip(np.cos(2 * np.pi * (y + wander) / period + rng.uniform(0, 2 * np.pi)),
                     0.0, 1.0) ** 3
    f_depth = float(rng.uniform(0.3, 0.45)) * t0 * (1.0 - rho**6)
    bow, twist = rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1)
    yn, xn = y / (0.5 * wr), x / 0.5

    def build(sag: float) -> tuple[np.ndarray, np.ndarray]:
        mid = sag * ((yn**2 - 1.0 / 3.0) + bow * (xn**2 - 1.0 / 3.0) + twist * xn * yn)
        top = np.stack([x, y, mid + 0.5 * thick], axis=-1)
        bot = np.stack([x, y, mid - 0.5 * thick + f_depth * groove], axis=-1)
        return top, bot

    def extent(sag: float) -> float:
        top, bot = build(sag)
        return float(max(top[..., 2].max(), bot[..., 2].max())
                     - min(top[..., 2].min(), bot[..., 2].min()))

    # Slightly cupped across the width (the trunk's curvature): the cup fills the box's depth
    # beside the thickness, but its sagitta is capped at 0.22 of the width.
    target = min(dr, extent(0.0) + 0.22 * wr)
    sag = _solve_amplitude(extent, target)
    top, bot = build(sag)
    n_v = len(x)
    points = np.concatenate([top, bot])

    def vid(k: int, j: np.ndarray) -> np.ndarray:          # ring k (1..n_r), ray j
        return 1 + (k - 1) * n_a + np.mod(j, n_a)

    j = np.arange(n_a)
    ring_quads = [np.stack([np.zeros(n_a, int), vid(1, j), vid(1, j + 1), np.zeros(n_a, int)],
                           1)]
    for k in range(2, n_r + 1):
        ring_quads.append(np.stack([vid(k - 1, j), vid(k, j), vid(k, j + 1), vid(k - 1, j + 1)],
                                   1))
    q_top = np.concatenate(ring_quads)           # counter-clockwise seen from +z: normal +z
    q_bot = q_top[:, ::-1] + n_v
    # The outline: the outer ring, counter-clockwise seen from +z.
    b = vid(n_r, j)
    b1 = np.roll(b, -1)
    q_rim = np.stack([b, b + n_v, b1 + n_v, b1], axis=1)
    quads = np.concatenate([q_top, q_bot, q_rim])
    face = np.concatenate([np.full(len(q_top), PLATE_INNER), np.full(len(q_bot), PLATE_OUTER),
                           np.full(len(q_rim), PLATE_RIM)])
    points = points - _mesh_volume_centroid(points, quads)
    p = points[quads]
    cen = p.mean(axis=1)
    nrm = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    # Distance from the outline in the plate's plane: to the boundary polygon's segments.
    ring = 0.5 * (points[b] + points[b + n_v])
    a2, b2 = ring[:, :2], np.roll(ring, -1, axis=0)[:, :2]
    d = b2 - a2
    rel = cen[:, None, :2] - a2[None]
    u = np.clip((rel * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(rel - u[..., None] * d, axis=-1).min(axis=1)
    dist[face == PLATE_RIM] = 0.0
    fur = np.zeros(len(quads))
    g_flat = np.concatenate([np.zeros(n_v), groove])
    fur[face == PLATE_OUTER] = g_flat[q_bot].mean(axis=1)
    # The rim's outward normals at its vertices: the mean of the two rim quads meeting there.
    n_rim = nrm[face == PLATE_RIM]
    rn = n_rim + np.roll(n_rim, 1, axis=0)
    rn[:, 2] = 0.0
    rn /= np.maximum(np.linalg.norm(rn, axis=1, keepdims=True), 1e-12)
    return PlateMesh(points, quads, nrm, cen, face, dist, np.arctan2(cen[:, 1], cen[:, 0]),
                     fur, ring, rn, t0)


def plate_mesh(dims: np.ndarray) -> PlateMesh:
    """The bark plate of the body of bounding box ``dims`` (L, W, D) (3,) m (see
    :class:`PlateMesh`): its outline fills L x W; its thickness is ``0.55 D`` kept within
    0.1-0.2 L, and its cupping fills the rest of D up to a sagitta of 0.22 W (a deeper box holds
    a plate less deep than itself). Built for the proportions and scaled by L."""
    L, W, D = (float(x) for x in dims)
    u = _unit_plate((round(W / L, 6), round(D / L, 6)))
    return PlateMesh(u.points * L, u.quads, u.normals, u.centres * L, u.face, u.edge_dist * L,
                     u.angle, u.furrow, u.rim * L, u.rim_normal, u.thickness * L)


def plate_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the plate's vertices: the convex hull of their
    projections is the hull of its silhouette."""
    return np.asarray(position, float) + plate_mesh(dims).points @ np.asarray(R, float).T


# ---------------------------------------------------------------------------------------------
# The charred eucalypt twig (the held-out ``twig`` appearance)
# ---------------------------------------------------------------------------------------------
#: The twig's side grid: rings along its length and points round each ring (the side has
#: TWIG_N_LENGTH x TWIG_N_AROUND quads, each end cap TWIG_N_AROUND).
TWIG_N_LENGTH, TWIG_N_AROUND = 28, 24
#: Face codes of :attr:`TwigMesh.face`: the side (bark / char), the sawn butt end (-x), the
#: broken tip end (+x).
TWIG_SIDE, TWIG_BUTT, TWIG_TIP = 0, 1, 2


@dataclass(frozen=True)
class TwigMesh:
    """A short length of eucalypt twig (a solid, slightly oval wooden cylinder along body x) as a
    closed quad mesh (body frame, m): tapering towards its broken tip end (+x), bowed, with
    shallow longitudinal bark ridges and one or two knot bulges (old side-shoot bases), a flat
    sawn butt (-x) and a ragged broken tip.

    ``points`` (P, 3) vertices; ``quads`` (Q, 4) vertex indices wound so that
    ``(p2 - p0) x (p3 - p1)`` points outwards; ``normals`` (Q, 3) outward unit normals;
    ``centres`` (Q, 3); ``face`` (Q,) :data:`TWIG_SIDE`, :data:`TWIG_BUTT` or :data:`TWIG_TIP`;
    ``s`` (Q,) 0..1 along the length (butt to tip; the caps 0 and 1); ``phi`` (Q,) rad round
    it; ``knot`` (Q,) 0..1 how much of a knot's bulge the quad carries. The char's checking
    cracks (:func:`twig_mesh`): ``crack_pts`` (C, 3) samples along them on the side,
    ``crack_normals`` (C, 3) the side's normal there, ``crack_ring`` (C,) bool (a transverse
    crack; else longitudinal), ``crack_step`` m the samples' spacing. The twig's volume
    centroid (its centre of mass: uniform density) is the origin; its bounding box spans the
    body's L x W x D exactly.
    """

    points: np.ndarray
    quads: np.ndarray
    normals: np.ndarray
    centres: np.ndarray
    face: np.ndarray
    s: np.ndarray
    phi: np.ndarray
    knot: np.ndarray
    crack_pts: np.ndarray
    crack_normals: np.ndarray
    crack_ring: np.ndarray
    crack_step: float


def _twig_seed(ratios: tuple[float, float]) -> int:
    import zlib

    return zlib.crc32(f"twig:{ratios[0]:.6f}:{ratios[1]:.6f}".encode())


@lru_cache(maxsize=64)
def _unit_twig(ratios: tuple[float, float]) -> TwigMesh:
    """The twig of length 1 for box proportions (W / L, D / L), drawn from a seed of the
    proportions (so that the renderer and the truth's silhouette build the same twig)."""
    wr, dr = ratios
    rng = np.random.default_rng([_twig_seed(ratios), 4409])
    n_l, n_a = TWIG_N_LENGTH, TWIG_N_AROUND
    s = np.linspace(0.0, 1.0, n_l + 1)
    phi = 2 * np.pi * np.arange(n_a) / n_a
    S, P = np.meshgrid(s, phi, indexing="ij")                          # (n_l + 1, n_a)
    # Taper towards the tip (a twig thins away from its parent branch); shallow bark ridges
    # along the grain; one or two knot bulges where side shoots grew.
    taper = 1.0 - float(rng.uniform(0.15, 0.3)) * S
    m_r = int(rng.integers(7, 12))
    ridge = 1.0 + float(rng.uniform(0.015, 0.03)) * np.cos(m_r * P + rng.uniform(0, 6.3)
                                                           + 0.8 * S)
    knot = np.zeros_like(S)
    for _ in range(int(rng.integers(1, 3))):
        s0, p0 = rng.uniform(0.25, 0.75), rng.uniform(0, 2 * np.pi)
        dp = np.angle(np.exp(1j * (P - p0)))
        knot = np.maximum(knot, np.exp(-0.5 * (((S - s0) / 0.05) ** 2 + (dp / 0.45) ** 2)))
    radius = taper * ridge * (1.0 + 0.12 * knot)
    # A ragged broken tip: the last ring's end wanders back by up to 6 % of the length.
    ragged = np.zeros_like(S)
    ragged[-1] = -0.06 * np.abs(np.sin(0.5 * (P[-1] * rng.uniform(1.5, 3.5) + rng.uniform(0, 6.3))))
    bow_dir = rng.uniform(0, 2 * np.pi)
    bow = float(rng.uniform(0.02, 0.05)) * (1.0 - 4.0 * (S - 0.5) ** 2)
    x = S - 0.5 + ragged
    y = 0.5 * wr * radius * np.cos(P) + bow * np.cos(bow_dir)
    z = 0.5 * dr * radius * np.sin(P) + bow * np.sin(bow_dir)
    # The caps' centres: the butt flat, the tip a little in from its ragged rim.
    side = np.stack([x, y, z], -1).reshape(-1, 3)
    c_butt = side[:n_a].mean(axis=0)
    c_tip = side[-n_a:].mean(axis=0) + [0.02, 0.0, 0.0]
    points = np.concatenate([side, [c_butt, c_tip]])
    # Fill L x W x D exactly.
    lo, hi = points.min(axis=0), points.max(axis=0)
    points = (points - 0.5 * (lo + hi)) / (hi - lo) * np.array([1.0, wr, dr])
    i_b, i_t = len(side), len(side) + 1

    def vid(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return i * n_a + np.mod(j, n_a)

    ii, jj = np.meshgrid(np.arange(n_l), np.arange(n_a), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    # (ring i, j) -> (i, j + 1) -> (i + 1, j + 1) -> (i + 1, j): outward for phi counter-
    # clockwise about +x (checked below by the volume's sign).
    q_side = np.stack([vid(ii, jj), vid(ii, jj + 1), vid(ii + 1, jj + 1), vid(ii + 1, jj)], 1)
    j = np.arange(n_a)
    q_butt = np.stack([np.full(n_a, i_b), vid(0, j + 1), vid(0, j), np.full(n_a, i_b)], 1)
    q_tip = np.stack([np.full(n_a, i_t), vid(n_l, j), vid(n_l, j + 1), np.full(n_a, i_t)], 1)
    quads = np.concatenate([q_side, q_butt, q_tip])
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    a, b, c = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        quads = quads[:, ::-1]
    points = points - _mesh_volume_centroid(points, quads)
    face = np.concatenate([np.full(len(q_side), TWIG_SIDE), np.full(n_a, TWIG_BUTT),
                           np.full(n_a, TWIG_TIP)])
    pq = points[quads]
    cen = pq.mean(axis=1)
    nrm = np.cross(pq[:, 2] - pq[:, 0], pq[:, 3] - pq[:, 1])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    s_q = np.concatenate([(ii + 0.5) / n_l, np.zeros(n_a), np.ones(n_a)])
    phi_q = np.concatenate([(jj + 0.5) / n_a * 2 * np.pi, (j + 0.5) / n_a * 2 * np.pi,
                            (j + 0.5) / n_a * 2 * np.pi])
    knot_q = np.concatenate([knot[ii, jj], np.zeros(2 * n_a)])
    # The char's checking (drying shrinkage of the char layer): transverse cracks across the
    # grain every 0.07-0.12 of the length (each round 0.5-1 of the girth), and longitudinal
    # ones along it at 5-8 places round the girth, each between two transverse cracks.
    grid = points[:len(side)].reshape(n_l + 1, n_a, 3)
    step = 0.012
    cs, cp, ring = [], [], []
    s_r = float(rng.uniform(0.03, 0.08))
    rings = []
    while s_r < 0.97:
        rings.append(s_r)
        span, start = rng.uniform(0.5, 1.0), rng.uniform(0, 2 * np.pi)
        n = max(int(span * 2 * np.pi * 0.5 * max(wr, dr) / step), 2)
        cs.append(np.full(n, s_r))
        cp.append(start + np.linspace(0.0, span * 2 * np.pi, n))
        ring.append(np.ones(n, bool))
        s_r += float(rng.uniform(0.07, 0.12))
    for _ in range(int(rng.integers(5, 9))):
        k0 = int(rng.integers(0, max(len(rings) - 1, 1)))
        k1 = min(k0 + int(rng.integers(1, 4)), len(rings) - 1)
        a0, a1 = rings[k0], rings[k1] if k1 > k0 else min(rings[k0] + 0.1, 0.97)
        n = max(int((a1 - a0) / step), 2)
        cs.append(np.linspace(a0, a1, n))
        cp.append(np.full(n, rng.uniform(0, 2 * np.pi)) + rng.normal(0.0, 0.04, n))
        ring.append(np.zeros(n, bool))
    cs_a, cp_a = np.concatenate(cs), np.mod(np.concatenate(cp), 2 * np.pi)
    fi, fj = cs_a * n_l, cp_a / (2 * np.pi) * n_a
    i0 = np.clip(np.floor(fi).astype(int), 0, n_l - 1)
    j0 = np.floor(fj).astype(int) % n_a
    u, v = (fi - i0)[:, None], (fj - np.floor(fj))[:, None]
    j1 = (j0 + 1) % n_a
    c_pts = ((1 - u) * (1 - v) * grid[i0, j0] + (1 - u) * v * grid[i0, j1]
             + u * (1 - v) * grid[i0 + 1, j0] + u * v * grid[i0 + 1, j1])
    c_nrm = nrm[i0 * n_a + j0]
    return TwigMesh(points, quads, nrm, cen, face, s_q, phi_q, knot_q, c_pts, c_nrm,
                    np.concatenate(ring), step)


def twig_mesh(dims: np.ndarray) -> TwigMesh:
    """The twig of the body of bounding box ``dims`` (L, W, D) (3,) m (see :class:`TwigMesh`):
    built for the proportions (its checking cracks too) and scaled by L."""
    L, W, D = (float(x) for x in dims)
    u = _unit_twig((round(W / L, 6), round(D / L, 6)))
    return TwigMesh(u.points * L, u.quads, u.normals, u.centres * L, u.face, u.s, u.phi, u.knot,
                    u.crack_pts * L, u.crack_normals, u.crack_ring, u.crack_step * L)


def twig_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (N, 3) in the tunnel frame of the twig's vertices: the convex hull of their
    projections is the hull of its silhouette."""
    return np.asarray(position, float) + twig_mesh(dims).points @ np.asarray(R, float).T
