"""Local Jacobians of the smoother's residuals computed directly, frame by frame (O(T)).

:func:`fbtrack.estimate.blocksolve.local_jacobians` recovers the per-frame Jacobian pieces of any
linear map from ``2 d + G`` vmapped forward products; that is generic (it also serves
optimistix's damped operator) but each probe pushes a full (T, d) tangent through the whole
residual function. Here the structure of :func:`fbtrack.estimate.model.residuals` is used
instead: a reprojection residual depends on its frame's position (3 of the d states) and on its
own camera's 6 pose globals, a process residual on two neighbouring states and the physical
globals (air mapping or g), a wall hinge on one position, a state prior on one state, so each is
differentiated with ``jax.jacfwd`` on its few inputs (vmapped over frames). The result has the
same :class:`~fbtrack.estimate.blocksolve.LocalJacobians` layout (leaves in the residual tree's
order), so ``blocks_from_local``, ``apply_transpose`` and the MCMC inner model use it unchanged;
``tests/estimate/test_blocksolve.py`` checks it against the probes to rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from fbtrack.estimate.blocksolve import Blocks, LocalJacobians
from fbtrack.estimate.camera_jax import pixels_from_camera_frame, so3_exp
from fbtrack.estimate.model import (
    Problem,
    ar1_masks,
    loss_scale,
    outlier_density,
    physical_globals,
    residuals,
    robust_code,
    seen_points,
    wall_residuals,
)

__all__ = ["direct_local_jacobians", "direct_normal"]


def _obs_pc(pc, K, dist, uv, m, sig, c, k, robust):
    """Whitened, robustified reprojection residual (2,) of a camera-frame point ``pc`` (as in
    :func:`fbtrack.estimate.model.residuals`)."""
    e = (pixels_from_camera_frame(pc, K, dist) - uv) / sig
    e = jnp.where(m > 0, e, 0.0)
    s = jnp.sum(e * e)
    scale = loss_scale(s, k, robust, c)
    return e * (scale * m)


def _obs_pair(pc1, pc0, K, dist, uv1, uv0, m, sig, rho, c, k, robust):
    """Whitened, robustified AR(1) innovation (2,) of a camera's pixel error at a frame from
    the camera-frame points of that frame ``pc1`` and the one before ``pc0`` (as in
    :func:`fbtrack.estimate.model.observation_residuals`)."""
    e1 = (pixels_from_camera_frame(pc1, K, dist) - uv1) / sig
    e0 = (pixels_from_camera_frame(pc0, K, dist) - uv0) / sig
    eta = jnp.where(m > 0, (e1 - rho * e0) / jnp.sqrt(1.0 - rho * rho), 0.0)
    s = jnp.sum(eta * eta)
    scale = loss_scale(s, k, robust, c)
    return eta * (scale * m)


def _pose(zc, R0, t0, Lc):
    delta = Lc @ zc
    return so3_exp(delta[:3]) @ R0, t0 + delta[3:]


def _pieces(y: dict, pb: Problem):
    """Residuals and the structured (nonzero) Jacobian pieces: ``Jp`` (T, C, 2, 3) obs by
    position, ``Jz`` (T, C, 2, 6) obs by the frame's camera globals, ``J0, J1`` (T-1, m, d)
    and ``Jgs`` (T-1, m, G - 6 R C) process residuals by the two states and the physical
    globals (masked), ``Jw`` (T, 4, d) walls, and ``ar``: None for white pixel errors, else
    the AR(1) innovations' pieces ``(Ja0, Ja1, Jaz)``: (T-1, C, 2, 3) by the earlier and the
    later frame's position and (T-1, C, 2, 6) by the camera globals."""
    traj, glob = y["traj"], y["glob"]
    C, R = pb.n_cams, pb.n_runs
    nc = R * C * 6
    dtype = traj.dtype
    r = residuals(y, pb)
    # Reprojection: the pose (R, t) of each run's camera and its derivative in the camera's 6
    # whitened globals once; per frame only d residual / d camera-frame point (3 inputs).
    zc = glob[:nc].reshape(R, C, 6)
    Rc, tc = jax.vmap(jax.vmap(_pose))(zc, pb.R0, pb.t0, pb.Lcam)
    dR, dt_ = jax.vmap(jax.vmap(jax.jacfwd(_pose)))(zc, pb.R0, pb.t0, pb.Lcam)
    run = pb.run
    Rf, tf = Rc[run], tc[run]  # (T, C, 3, 3), (T, C, 3)
    p = seen_points(traj, pb)
    pc = jnp.einsum("tcij,tj->tci", Rf, p) + tf
    dpc = jnp.einsum("tcijk,tj->tcik", dR[run], p) + dt_[run]  # (T, C, 3, 6)
    first = pb.mask if pb.obs_rho is None else ar1_masks(pb)[0]
    cden = outlier_density(pb)[run]  # (T, C): the gross-error mixture's density ratio
    code = robust_code(pb)
    Jpc = jax.vmap(jax.vmap(jax.jacfwd(_obs_pc), in_axes=(0, 0, 0, 0, 0, 0, 0, None, None)),
                   in_axes=(0, 0, 0, 0, 0, 0, 0, None, None))(
        pc, pb.K[run], pb.dist[run], pb.uv, first, pb.sigma[run], cden, pb.huber_k, code)
    Jp = jnp.einsum("tcki,tcij->tckj", Jpc, Rf)  # (T, C, 2, 3)
    Jz = jnp.einsum("tcki,tcij->tckj", Jpc, dpc)  # (T, C, 2, 6)
    cw = pb.cam_w
    if cw is not None:  # the single-view cut (see model.predicted_pixels)
        Jz = Jz * cw[:, None, None, None]
    ar = None
    if pb.obs_rho is not None:
        _, cont = ar1_masks(pb)
        r1 = run[1:]
        ax = (0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)
        Jq1, Jq0 = jax.vmap(jax.vmap(jax.jacfwd(_obs_pair, argnums=(0, 1)), in_axes=ax),
                            in_axes=ax)(
            pc[1:], pc[:-1], pb.K[r1], pb.dist[r1], pb.uv[1:], pb.uv[:-1], cont,
            pb.sigma[r1], pb.obs_rho[r1], cden[1:], pb.huber_k, code)
        Ja0 = jnp.einsum("tcki,tcij->tckj", Jq0, Rf[:-1])
        Ja1 = jnp.einsum("tcki,tcij->tckj", Jq1, Rf[1:])
        Jz0 = jnp.einsum("tcki,tcij->tckj", Jq0, dpc[:-1])
        Jz1 = jnp.einsum("tcki,tcij->tckj", Jq1, dpc[1:])
        if cw is not None:
            Jz0 = Jz0 * cw[:-1, None, None, None]
            Jz1 = Jz1 * cw[1:, None, None, None]
        ar = (Ja0, Ja1, Jz0 + Jz1)

    # Process residuals: d/d (x_t, x_t+1, physical globals).
    def proc_one(x0, x1, gsub, u0, u1, *pair):
        gl = jnp.concatenate([jnp.zeros(nc, dtype), gsub])
        return pb.process.pair_residual(x0, x1, u0, u1, physical_globals(gl, pb), pb.consts,
                                        *pair)

    pair = pb.process.pair_args(pb.dt)
    ax = (0, 0, None, 0, 0) + (0,) * len(pair)
    J0, J1, Jgs = jax.vmap(jax.jacfwd(proc_one, argnums=(0, 1, 2)), in_axes=ax)(
        traj[:-1], traj[1:], glob[nc:], pb.inputs[:-1], pb.inputs[1:], *pair)
    w = pb.proc_w[:, None, None]
    Jw = jax.vmap(jax.jacfwd(lambda x: wall_residuals(x[None], pb)[0]))(traj)  # (T, 4, d)
    return r, Jp, Jz, J0 * w, J1 * w, Jgs * w, Jw, ar


def _seen_full(Jpos: jnp.ndarray, pb: Problem, d: int) -> jnp.ndarray:
    """Pixel rows' Jacobian by the whole state (n, m, d) from the one by the seen point
    ``Jpos`` (n, m, 3): the position's columns, and the centre offset's where there is one
    (the cameras see p + o)."""
    n, m = Jpos.shape[:2]
    X = jnp.zeros((n, m, d), Jpos.dtype).at[:, :, :3].set(Jpos)
    if pb.n_off:
        X = X.at[:, :, pb.off].set(Jpos)
    return X


def _camera_border(Jpos: jnp.ndarray, Jz: jnp.ndarray, onehot: jnp.ndarray) -> jnp.ndarray:
    """``J_pos^T J_cam`` of pixel rows laid out in the camera globals: (n, 3, R C 6) from
    ``Jpos`` (n, C, 2, 3), ``Jz`` (n, C, 2, 6) and each row's run ``onehot`` (n, R)."""
    n = Jpos.shape[0]
    Wc = _btm(Jpos, Jz)  # (n, C, 3, 6)
    Wcam = onehot[:, :, None, None, None] * Wc[:, None]  # (n, R, C, 3, 6)
    return jnp.moveaxis(Wcam, 3, 1).reshape(n, 3, -1)


def _offset_pieces(pb: Problem):
    """The centre offset's AR(1) residuals are linear: d r / d o_t and d r / d o_t+1 (T-1, 3),
    diagonal per axis (masked)."""
    w = pb.proc_w[:, None]
    return -pb.off_a / pb.off_s * w, w / pb.off_s


def _btm(a, b):
    """``a^T b`` per frame: (n, m, i), (n, m, j) -> (n, i, j)."""
    return jnp.matmul(jnp.swapaxes(a, -1, -2), b)


def direct_normal(y: dict, pb: Problem):
    """The Gauss-Newton system at ``y`` from the structured pieces, without dense local
    Jacobians: returns ``(r, blocks, bt, bg)`` with ``blocks`` of ``J^T J`` (as
    :func:`~fbtrack.estimate.blocksolve.blocks_from_local` gives) and ``(bt (T, d), bg (G,))``
    = ``J^T r``. Only nonzero pieces are multiplied: positions (3 of d) for the pixels, each
    camera's 6 globals for its own pixels, the physical globals for the process residuals."""
    traj, glob = y["traj"], y["glob"]
    T, d = traj.shape
    G = glob.shape[0]
    C, R = pb.n_cams, pb.n_runs
    nc = R * C * 6
    ng = G - nc
    dtype = traj.dtype
    r, Jp, Jz, J0, J1, Jgs, Jw, ar = _pieces(y, pb)
    ro = r["obs"]  # (T, C, 2)
    rp = r["proc"]  # (T-1, m)
    pw2 = pb.prior_w ** 2
    # Diagonal blocks.
    Do = _btm(Jp.reshape(T, C * 2, 3), Jp.reshape(T, C * 2, 3))
    Dp = Do + _btm(Jw[:, :, :3], Jw[:, :, :3])
    D = jnp.zeros((T, d, d), dtype).at[:, :3, :3].add(Dp)
    D = D + pw2[:, :, None] * jnp.eye(d, dtype=dtype)[None]
    z = jnp.zeros((1, d, d), dtype)
    D = D + jnp.concatenate([_btm(J0, J0), z]) + jnp.concatenate([z, _btm(J1, J1)])
    B = _btm(J0, J1)
    o = pb.off
    if pb.n_off:
        # The pixels see p + o: the same position Jacobian on the offset; its AR(1) is diagonal.
        a0, a1 = _offset_pieces(pb)
        D = D.at[:, :3, o].add(Do).at[:, o, :3].add(Do).at[:, o, o].add(Do)
        eye3 = jnp.eye(3, dtype=dtype)
        D = D.at[:-1, o, o].add(a0[:, :, None] ** 2 * eye3).at[1:, o, o].add(
            a1[:, :, None] ** 2 * eye3)
        B = B.at[:, o, o].add((a0 * a1)[:, :, None] * eye3)
    # Border: each frame's camera block, then the physical globals from the process.
    onehot = (pb.run[:, None] == jnp.arange(R)[None, :]).astype(dtype)  # (T, R)
    Wcam = _camera_border(Jp, Jz, onehot)  # (T, 3, nc)
    zg = jnp.zeros((1, d, ng), dtype)
    Wphys = jnp.concatenate([_btm(J0, Jgs), zg]) + jnp.concatenate([zg, _btm(J1, Jgs)])
    Wc_full = jnp.zeros((T, d, nc), dtype).at[:, :3, :].set(Wcam)
    if pb.n_off:
        Wc_full = Wc_full.at[:, o, :].set(Wcam)
    if ar is not None:
        # AR(1) innovations couple a camera's pixels at t and t+1: blocks D, B, the camera
        # border from both frames, and a per-camera block in C.
        Ja0, Ja1, Jaz = ar
        X0 = _seen_full(Ja0.reshape(T - 1, C * 2, 3), pb, d)
        X1 = _seen_full(Ja1.reshape(T - 1, C * 2, 3), pb, d)
        D = D + jnp.concatenate([_btm(X0, X0), z]) + jnp.concatenate([z, _btm(X1, X1)])
        B = B + _btm(X0, X1)
        oh1 = onehot[1:]
        zc = jnp.zeros((1, 3, nc), dtype)
        Wa = (jnp.concatenate([_camera_border(Ja0, Jaz, oh1), zc])
              + jnp.concatenate([zc, _camera_border(Ja1, Jaz, oh1)]))  # (T, 3, nc)
        Wc_full = Wc_full.at[:, :3, :].add(Wa)
        if pb.n_off:
            Wc_full = Wc_full.at[:, o, :].add(Wa)
    W = jnp.concatenate([Wc_full, Wphys], axis=2)
    # Global block: camera blocks (per run and camera), physical globals, the unit prior.
    Cz = jnp.einsum("tr,tckj,tckl->rcjl", onehot, Jz, Jz)  # (R, C, 6, 6)
    if ar is not None:
        Cz = Cz + jnp.einsum("tr,tckj,tckl->rcjl", oh1, Jaz, Jaz)
    Cm = jnp.zeros((G, G), dtype)
    for i in range(R):
        for c in range(C):
            k = (i * C + c) * 6
            Cm = Cm.at[k:k + 6, k:k + 6].add(Cz[i, c])
    Cm = Cm.at[nc:, nc:].add(jnp.einsum("tmg,tmh->gh", Jgs, Jgs)) + jnp.eye(G, dtype=dtype)
    # Gradient J^T r.
    go = jnp.einsum("tcki,tck->ti", Jp, ro)
    bt = jnp.zeros((T, d), dtype).at[:, :3].add(go)
    bt = bt.at[:, :3].add(jnp.einsum("tki,tk->ti", Jw[:, :, :3], r["walls"]))
    if pb.n_off:
        ro_off = r["offset_proc"]
        bt = bt.at[:, o].add(go).at[:-1, o].add(a0 * ro_off).at[1:, o].add(a1 * ro_off)
    bt = bt + pb.prior_w * r["state_prior"]
    zt = jnp.zeros((1, d), dtype)
    bt = bt + jnp.concatenate([jnp.einsum("tki,tk->ti", J0, rp), zt]) + jnp.concatenate(
        [zt, jnp.einsum("tki,tk->ti", J1, rp)])
    gz = jnp.einsum("tr,tckj,tck->rcj", onehot, Jz, ro).reshape(nc)
    if ar is not None:
        ra = r["obs_ar"]  # (T-1, C, 2)
        ga = (jnp.concatenate([jnp.einsum("tmi,tm->ti", X0, ra.reshape(T - 1, -1)), zt])
              + jnp.concatenate([zt, jnp.einsum("tmi,tm->ti", X1, ra.reshape(T - 1, -1))]))
        bt = bt + ga
        gz = gz + jnp.einsum("tr,tckj,tck->rcj", oh1, Jaz, ra).reshape(nc)
    bg = r["glob_prior"] + jnp.concatenate([gz, jnp.einsum("tmg,tm->g", Jgs, rp)])
    return r, Blocks(D, B, W, Cm), bt, bg


def direct_local_jacobians(y: dict, pb: Problem) -> tuple[dict, LocalJacobians]:
    """Residuals at ``y`` and their local Jacobians, frame by frame.

    Returns ``(r, lj)``: ``r`` the residual pytree of :func:`~fbtrack.estimate.model.residuals`
    and ``lj`` its :class:`~fbtrack.estimate.blocksolve.LocalJacobians` (``obs``: frame leaf,
    m = 2 C; ``proc``: pair leaf; ``state_prior``, ``walls``: frame leaves; ``glob_prior``:
    global leaf), equal to what the probes of ``local_jacobians`` give.
    """
    traj, glob = y["traj"], y["glob"]
    T, d = traj.shape
    G = glob.shape[0]
    C, R = pb.n_cams, pb.n_runs
    nc = R * C * 6
    dtype = traj.dtype
    run = pb.run
    r, Jp, Jz, J0, J1, Jgs, Jw, ar = _pieces(y, pb)
    Jx_obs = jnp.concatenate([Jp.reshape(T, C * 2, 3), jnp.zeros((T, C * 2, d - 3), dtype)],
                             axis=2)
    if pb.n_off:
        Jx_obs = Jx_obs.at[:, :, pb.off].set(Jp.reshape(T, C * 2, 3))
    onehot = (run[:, None] == jnp.arange(R)[None, :]).astype(dtype)  # (T, R)
    sel = onehot[:, None, None, :, None, None] * jnp.eye(C, dtype=dtype)[None, :, None, None, :,
                                                                          None]
    Jg_cam = (sel * Jz[:, :, :, None, None, :]).reshape(T, C * 2, nc)
    Jg_obs = jnp.concatenate([Jg_cam, jnp.zeros((T, C * 2, G - nc), dtype)], axis=2)

    m_p = J0.shape[1]
    Jg_proc = jnp.concatenate([jnp.zeros((T - 1, m_p, nc), dtype), Jgs], axis=2)
    Jx_prior = pb.prior_w[:, :, None] * jnp.eye(d, dtype=dtype)[None]

    parts = {
        "glob_prior": ("global", (jnp.eye(G, dtype=dtype),)),
        "obs": ("frame", (Jx_obs, Jg_obs)),
        "proc": ("pair", (J0, J1, Jg_proc)),
        "state_prior": ("frame", (Jx_prior, jnp.zeros((T, d, G), dtype))),
        "walls": ("frame", (Jw, jnp.zeros((T, Jw.shape[1], G), dtype))),
    }
    if ar is not None:
        Ja0, Ja1, Jaz = ar
        sel_a = onehot[1:, None, None, :, None, None] * jnp.eye(C, dtype=dtype)[
            None, :, None, None, :, None]
        Jg_ar = (sel_a * Jaz[:, :, :, None, None, :]).reshape(T - 1, C * 2, nc)
        parts["obs_ar"] = ("pair", (_seen_full(Ja0.reshape(T - 1, C * 2, 3), pb, d),
                                    _seen_full(Ja1.reshape(T - 1, C * 2, 3), pb, d),
                                    jnp.concatenate([Jg_ar, jnp.zeros((T - 1, C * 2, G - nc),
                                                                      dtype)], axis=2)))
    if pb.n_off:
        a0, a1 = _offset_pieces(pb)
        sel = jnp.zeros((3, d), dtype).at[:, pb.off].set(jnp.eye(3, dtype=dtype))
        parts["offset_proc"] = ("pair", (a0[:, :, None] * sel[None], a1[:, :, None] * sel[None],
                                         jnp.zeros((T - 1, 3, G), dtype)))
    leaves, treedef = jax.tree_util.tree_flatten(r)
    keys = sorted(r)  # dict leaves flatten in sorted key order
    assert len(keys) == len(leaves) and set(keys) == set(parts)
    kinds = tuple(parts[k][0] for k in keys)
    return r, LocalJacobians(kinds, tuple(parts[k][1] for k in keys), treedef)
