"""Parameter layout, whitened residuals, priors and gauge of the smoother.

Unknowns are the pytree ``{"traj": (T, d), "glob": (G,)}`` (see :mod:`.dynamics` for the state).
``glob`` is stored *whitened* by its prior, so every global has a unit-scale prior residual (LM's
damping is lambda I, so this keeps the unknowns on comparable scales):

- camera pose refinements, per run and camera: ``delta = L_c z`` with ``L_c L_c^T`` the
  calibration's ``pose_cov`` and delta = (d_omega rad, d_t m), ``R = Exp(d_omega) R0``,
  ``t = t0 + d_t``; layout ``z[(r * C + c) * 6 : ... + 6]``;
- the process model's physical globals (``pb.process.global_names``: the air mapping's four
  coefficients for the tunnel-drag models, g for the ballistic ones, ...) = prior mean + prior sd
  * z (``glob_mean``, ``glob_sd``), after the cameras.

The process model (:mod:`fbtrack.estimate.models`) is an object in the problem (``pb.process``):
it owns the state layout, its globals, its acceleration and process residual, and its noise.

Gauge: the tunnel frame is the calibration's (the surveyed board poses); the camera priors pin
it, gravity in the dynamics fixes scale and the vertical. Residuals (all whitened, unit
variance): reprojection of the distorted detections (robust, masked where missing: Huber, or
the redescending Cauchy loss ``k^2 log(1 + s / k^2)`` that gives a gross error almost no pull),
process residuals between neighbouring frames (masked across run boundaries and padding),
per-frame state priors (weak ones on each run's first frame; known v_T of reference runs), the
walls of the working section (what the experimenter knows: the brand's centre is inside,
``|x|, |y| <= s(z)/2`` and ``0 <= z <= length``; a one-sided hinge ``max(0, d) / softness`` on
the distance d outside, zero inside, so it only acts where the data would put the brand through
a wall) and the global priors. Every residual couples at most two neighbouring frames, so
``J^T J`` is block-arrow (:mod:`.blocksolve`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from fbtrack.estimate.camera_jax import pixels_from_camera_frame, so3_exp
from fbtrack.estimate.dynamics import AIR_NAMES
from fbtrack.estimate.models import AbstractProcessModel, get_model

__all__ = ["AIR_NAMES", "Problem", "residuals", "process_residuals", "wall_residuals",
           "offset_residuals", "seen_points", "observation_residuals", "ar1_masks",
           "ar1_innovations",
           "robust_scale", "mixture_scale", "outlier_density", "loss_scale", "robust_code",
           "mixture_cut",
           "inlier_rows_of", "camera_poses",
           "physical_globals", "n_globals", "glob_slices", "state_dim"]


def state_dim(model) -> int:
    """State dimension d of a process model (a name, class or instance)."""
    return len(get_model(model).state_names)


def n_globals(model, n_runs: int, n_cams: int) -> int:
    """Number G of global unknowns: 6 pose refinements per run and camera, then the model's
    physical globals."""
    return n_runs * n_cams * 6 + len(get_model(model).global_names)


def glob_slices(model, n_runs: int, n_cams: int) -> dict[str, slice]:
    """Where each group of globals lives in ``glob``: ``cameras`` and ``physical`` (the model's
    globals, in ``global_names`` order; empty for a model without any)."""
    nc = n_runs * n_cams * 6
    return {"cameras": slice(0, nc),
            "physical": slice(nc, nc + len(get_model(model).global_names))}


class Problem(eqx.Module):
    """Everything the residuals need, as arrays (one compiled function serves every problem of
    the same shapes). T frames (padded), C cameras, R runs.

    Cameras: ``K`` (R, C, 3, 3), ``dist`` (R, C, 5), ``R0`` (R, C, 3, 3), ``t0`` (R, C, 3),
    ``Lcam`` (R, C, 6, 6) Cholesky factor of the pose covariance, ``sigma`` (R, C) px.
    Observations: ``uv`` (T, C, 2) distorted px (0 where missing), ``mask`` (T, C) 0/1,
    ``run`` (T,) run index. Dynamics: ``dt`` (T-1,) s, ``inputs`` (T, n_in) the process
    model's per-frame inputs (``process.input_names``: the effective fan setting % of the
    tunnel-drag models; (T, 0) for the others), ``proc_w`` (T-1,) 0/1 (0 across runs and
    padding), ``process`` the process model with its noise arrays
    (:class:`~fbtrack.estimate.models.AbstractProcessModel`).
    Priors: ``prior_mean``, ``prior_w`` (T, d) (whitening weight, 0 = none), ``glob_mean``,
    ``glob_sd`` (k,) of the model's physical globals. ``consts`` (6,) the tunnel shape (see
    :func:`fbtrack.estimate.dynamics.air_speed`) then the unit vector of gravity, ``walls``
    (3,) = (length m, softness m, on 1/0), ``huber_k`` the robust threshold in sigma,
    ``robust`` 0 (Huber) or 1 (Cauchy).
    ``out_pi`` (R, C) or None: the gross-error mixture (``FitSettings.robust = "mixture"``):
    the probability that a camera's detection is not of the body at all (another blob, smoke,
    a reflection), placed anywhere in its image with equal density; the loss is then the
    mixture's (:func:`mixture_scale`: the Cauchy loss in its core, level beyond
    :func:`mixture_cut`), which replaces Huber's and Cauchy's.
    Centre offset (``n_off`` = 3, else 0; see :func:`seen_points`): the last 3 states are the
    offset o (m) of the point the cameras see from the body's centre, an AR(1) per pair and
    axis ``o1 = off_a o0 + off_s w`` (``off_a``, ``off_s`` (T-1, 3), 1 and m).
    ``cam_w`` (T,) 1/0 (None: all 1): whether a frame's reprojection residuals inform the camera
    globals (see :func:`predicted_pixels`; 0 for frames seen by fewer than two cameras when
    ``FitSettings.single_view_cut``).
    ``obs_rho`` (R, C) or None: the pixel errors' AR(1) coefficient per run and camera
    (``FitSettings.error_model = "ar1"``; None: white errors). ``sigma`` is then the errors'
    stationary sd, and the reprojection residuals are the AR(1)'s innovations
    (:func:`observation_residuals`).
    """

    K: jnp.ndarray
    dist: jnp.ndarray
    R0: jnp.ndarray
    t0: jnp.ndarray
    Lcam: jnp.ndarray
    sigma: jnp.ndarray
    uv: jnp.ndarray
    mask: jnp.ndarray
    run: jnp.ndarray
    dt: jnp.ndarray
    inputs: jnp.ndarray
    proc_w: jnp.ndarray
    process: AbstractProcessModel
    prior_mean: jnp.ndarray
    prior_w: jnp.ndarray
    glob_mean: jnp.ndarray
    glob_sd: jnp.ndarray
    consts: jnp.ndarray
    walls: jnp.ndarray
    huber_k: jnp.ndarray
    robust: jnp.ndarray
    off_a: jnp.ndarray | None = None
    off_s: jnp.ndarray | None = None
    n_off: int = eqx.field(static=True, default=0)
    cam_w: jnp.ndarray | None = None
    obs_rho: jnp.ndarray | None = None
    out_pi: jnp.ndarray | None = None

    @property
    def T(self) -> int:
        return self.uv.shape[0]

    @property
    def n_cams(self) -> int:
        return self.uv.shape[1]

    @property
    def n_runs(self) -> int:
        return self.K.shape[0]

    @property
    def model(self) -> str:
        """The process model's name."""
        return self.process.name

    @property
    def d(self) -> int:
        return len(self.process.state_names) + self.n_off

    @property
    def off(self) -> slice:
        """Where the centre offset lives in a state (empty without it)."""
        base = len(self.process.state_names)
        return slice(base, base + self.n_off)

    @property
    def G(self) -> int:
        return n_globals(self.process, self.n_runs, self.n_cams)

    @property
    def slices(self) -> dict[str, slice]:
        return glob_slices(self.process, self.n_runs, self.n_cams)


def camera_poses(glob: jnp.ndarray, pb: Problem) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Refined poses: (R (R, C, 3, 3), t (R, C, 3), delta (R, C, 6)) from whitened ``glob``."""
    z = glob[pb.slices["cameras"]].reshape(pb.n_runs, pb.n_cams, 6)
    delta = jnp.einsum("rcij,rcj->rci", pb.Lcam, z)
    dR = jax.vmap(jax.vmap(so3_exp))(delta[..., :3])
    return dR @ pb.R0, pb.t0 + delta[..., 3:], delta


def physical_globals(glob: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """The process model's globals (k,) in physical units from whitened ``glob``."""
    return pb.glob_mean + pb.glob_sd * glob[pb.slices["physical"]]


def seen_points(traj: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """The points (T, 3) m the cameras see: the body's centre p, plus the centre offset o where
    the state carries one (a blob detector's centre of what glows, common to the cameras)."""
    if pb.n_off:
        return traj[:, :3] + traj[:, pb.off]
    return traj[:, :3]


def predicted_pixels(traj: jnp.ndarray, glob: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Distorted pixels (T, C, 2) of the path through the refined cameras.

    Where ``pb.cam_w`` is 0 the poses enter through ``stop_gradient``: the same values, but the
    frame's pixels exert no pull on the camera globals (a cut, as for the air level: a frame seen
    by one camera leaves its depth unobserved, so its only camera information comes through the
    process model's prediction of where the brand is, which is least reliable exactly there).
    Every derivative of the model (LM, the Laplace linearisation, the noise EM) sees the cut."""
    R, t, _ = camera_poses(glob, pb)
    Rf, tf = R[pb.run], t[pb.run]  # (T, C, 3, 3), (T, C, 3)
    if pb.cam_w is not None:
        w = pb.cam_w > 0
        Rf = jnp.where(w[:, None, None, None], Rf, jax.lax.stop_gradient(Rf))
        tf = jnp.where(w[:, None, None], tf, jax.lax.stop_gradient(tf))
    pc = jnp.einsum("tcij,tj->tci", Rf, seen_points(traj, pb)) + tf
    return pixels_from_camera_frame(pc, pb.K[pb.run], pb.dist[pb.run])


def whitened_reprojection(traj: jnp.ndarray, glob: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Reprojection errors divided by each camera's sigma (T, C, 2), not robustified, not
    masked (meaningless where ``mask`` is 0)."""
    pred = predicted_pixels(traj, glob, pb)
    return (pred - pb.uv) / pb.sigma[pb.run][..., None]


def huber_scale(s: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """``sqrt(rho(s) / s)`` for Huber's rho on the squared whitened norm s: scaling a residual
    vector by it turns its squared norm into ``rho``; 1 inside the threshold."""
    k2 = k * k
    safe = jnp.maximum(s, k2)
    return jnp.where(s <= k2, 1.0, jnp.sqrt((2.0 * k * jnp.sqrt(safe) - k2) / safe))


def cauchy_scale(s: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """``sqrt(rho(s) / s)`` for the Cauchy (Lorentzian) ``rho(s) = k^2 log(1 + s / k^2)``: ~1 for
    inliers, and the pull of a residual falls off as ``1 / |e|`` beyond k sigma."""
    k2 = k * k
    safe = jnp.maximum(s, 1e-12)
    return jnp.where(s < 1e-8, 1.0 - 0.25 * s / k2, jnp.sqrt(k2 * jnp.log1p(safe / k2) / safe))


def mixture_scale(s: jnp.ndarray, c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """``sqrt(L(s) / s)`` for the gross-error mixture's loss on the squared whitened norm s of a
    2D error: ``-log p(e)`` of ``(1 - pi) f(e) + pi / A``, up to its value at 0, times 2, with
    ``f`` the Cauchy core (the density ``~ (1 + s / k^2)^(-k^2 / 2)`` whose ``-log`` is the
    Cauchy loss) and ``c`` the outlier density relative to the core's peak
    (:func:`outlier_density`): ``L(s) = 2 [log(1 + c) - log((1 + s / k^2)^(-k^2 / 2) + c)]``.
    For ``c -> 0`` this is the Cauchy loss ``k^2 log(1 + s / k^2)``; it levels off at
    ``2 log((1 + c) / c)`` beyond ``s = k^2 (c^(-2 / k^2) - 1)``, so a gross error has no
    pull on the path and, unlike under the Cauchy loss, none on the pixel sigma either (its
    term does not depend on sigma). ``dL/ds`` is the core's IRLS weight times the detection's
    responsibility."""
    safe = jnp.maximum(s, 1e-12)
    log_core = -0.5 * k * k * jnp.log1p(safe / (k * k))
    loss = 2.0 * (jnp.log1p(c) - jnp.logaddexp(log_core, jnp.log(c)))
    return jnp.where(s < 1e-8, jnp.sqrt(1.0 / (1.0 + c)), jnp.sqrt(jnp.maximum(loss, 0.0) / safe))


def outlier_density(pb: Problem) -> jnp.ndarray:
    """``c`` (R, C) of the gross-error mixture: ``pi / (1 - pi) * Z / A``, the density of a
    detection placed anywhere in the camera's image (area A px^2, taken as ``4 c_x c_y`` from
    the intrinsics) relative to the peak of the Cauchy core, whose normaliser is
    ``Z = 2 pi sigma^2 k^2 / (k^2 - 2)`` px^2. Zeros without the mixture."""
    if pb.out_pi is None:
        return jnp.zeros_like(pb.sigma)
    area = 4.0 * pb.K[..., 0, 2] * pb.K[..., 1, 2]
    k2 = pb.huber_k * pb.huber_k
    core = 2.0 * jnp.pi * pb.sigma ** 2 * k2 / (k2 - 2.0)
    return pb.out_pi / (1.0 - pb.out_pi) * core / area


def loss_scale(s: jnp.ndarray, k: jnp.ndarray, robust: jnp.ndarray, c: jnp.ndarray
               ) -> jnp.ndarray:
    """The residual scale of a robust loss: ``robust`` 0 Huber (threshold k), 1 Cauchy (k), 2 the
    gross-error mixture with a Cauchy core (k; density ratio c, :func:`mixture_scale`)."""
    return jnp.where(robust > 1.5, mixture_scale(s, jnp.maximum(c, 1e-300), k),
                     jnp.where(robust > 0, cauchy_scale(s, k), huber_scale(s, k)))


def mixture_cut(c: jnp.ndarray, k: jnp.ndarray) -> jnp.ndarray:
    """Squared whitened norm beyond which a detection is more likely a gross error than of the
    body under the mixture: where the Cauchy core falls to ``c``, ``k^2 (c^(-2/k^2) - 1)``."""
    k2 = k * k
    return k2 * jnp.expm1(-2.0 / k2 * jnp.log(jnp.maximum(c, 1e-300)))


def robust_code(pb: Problem) -> jnp.ndarray:
    """The loss code :func:`loss_scale` takes: 2 with the mixture, else ``pb.robust``."""
    return jnp.asarray(2.0) if pb.out_pi is not None else pb.robust


def robust_scale(s: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """The robust loss of the problem as a residual scale for rows (T, C) (or (T-1, C)):
    Huber, Cauchy or, with ``pb.out_pi``, the gross-error mixture."""
    c = outlier_density(pb)[pb.run[-s.shape[0]:]]
    return loss_scale(s, pb.huber_k, robust_code(pb), c)


def inlier_rows_of(s: jnp.ndarray, pb: Problem):
    """(T, C) bool of squared whitened norms ``s`` (T, C): the detections the pixel sigmas are
    estimated from, those within twice the robust threshold (and, with the mixture, more
    likely of the body than not: always so within 2k for any sensible rate). (Masking is the
    caller's.)"""
    inside = s <= (2.0 * pb.huber_k) ** 2
    if pb.out_pi is not None:
        c = outlier_density(pb)[pb.run[-s.shape[0]:]]
        inside = inside & (s < mixture_cut(c, pb.huber_k))
    return inside


def wall_residuals(traj: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Hinge residuals (T, 4) of the working section's walls: how far (in units of the softness)
    the centre is beyond the side walls in x and y, below the screen and above the exit."""
    s0, tan2 = pb.consts[0], pb.consts[1]
    length, soft, on = pb.walls[0], pb.walls[1], pb.walls[2]
    x, y, z = traj[:, 0], traj[:, 1], traj[:, 2]
    hw = 0.5 * (s0 + tan2 * z)
    d = jnp.stack([jnp.abs(x) - hw, jnp.abs(y) - hw, -z, z - length], axis=1)
    return on * jnp.maximum(d, 0.0) / soft


def ar1_masks(pb: Problem) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Where the AR(1) pixel errors start afresh and where they continue: ``first`` (T, C) 1/0,
    a detection whose camera did not see the previous frame of the same run (its error has the
    stationary distribution), and ``cont`` (T-1, C) 1/0, pair t -> t+1 both seen by the camera
    in one run (the innovation ``(e_t+1 - rho e_t) / sqrt(1 - rho^2)`` is the residual). A gap
    restarts the chain (the e_t-2 link of a missed frame is dropped: a little information lost,
    never invented)."""
    m = pb.mask
    cont = m[1:] * m[:-1] * (pb.proc_w[:, None] > 0)
    first = m.at[1:].multiply(1.0 - cont)
    return first, cont


def ar1_innovations(e: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Whitened innovations (T-1, C, 2) of the AR(1) pixel errors from the errors ``e``
    (T, C, 2) in stationary sd units (masked), zero where the chain does not continue."""
    _, cont = ar1_masks(pb)
    rho = pb.obs_rho[pb.run[1:]]  # (T-1, C)
    eta = (e[1:] - rho[..., None] * e[:-1]) / jnp.sqrt(1.0 - rho * rho)[..., None]
    return jnp.where(cont[..., None] > 0, eta, 0.0)


def observation_residuals(traj: jnp.ndarray, glob: jnp.ndarray, pb: Problem
                          ) -> dict[str, jnp.ndarray]:
    """Whitened, robustified reprojection residuals: ``{"obs": (T, C, 2)}`` for white errors;
    with AR(1) errors (``pb.obs_rho``) ``obs`` holds the detections where a camera's chain
    starts and ``obs_ar`` (T-1, C, 2) the innovations of those that continue it. The robust
    loss acts on each row's squared norm (an innovation, under AR(1): a gross error spoils its
    own row and the next, both down-weighted)."""
    e = whitened_reprojection(traj, glob, pb)
    e = jnp.where(pb.mask[..., None] > 0, e, 0.0)  # no term (and no gradient) where missing
    if pb.obs_rho is None:
        scale = robust_scale(jnp.sum(e * e, axis=-1), pb)
        return {"obs": e * (scale * pb.mask)[..., None]}
    first, cont = ar1_masks(pb)
    e0 = e * first[..., None]
    scale = robust_scale(jnp.sum(e0 * e0, axis=-1), pb)
    eta = ar1_innovations(e, pb)
    scale_ar = robust_scale(jnp.sum(eta * eta, axis=-1), pb)
    return {"obs": e0 * (scale * first)[..., None],
            "obs_ar": eta * (scale_ar * cont)[..., None]}


def residuals(y: dict[str, jnp.ndarray], pb: Problem) -> dict[str, jnp.ndarray]:
    """All whitened residuals of the model as a pytree (the least-squares function)."""
    traj, glob = y["traj"], y["glob"]
    proc = process_residuals(traj, physical_globals(glob, pb), pb)
    state_prior = (traj - pb.prior_mean) * pb.prior_w
    out = {**observation_residuals(traj, glob, pb), "proc": proc, "state_prior": state_prior,
           "walls": wall_residuals(traj, pb), "glob_prior": glob}
    if pb.n_off:
        out["offset_proc"] = offset_residuals(traj, pb)
    return out


def offset_residuals(traj: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Whitened AR(1) residuals (T-1, 3) of the centre offset, zero across runs and padding."""
    o = traj[:, pb.off]
    return (o[1:] - pb.off_a * o[:-1]) / pb.off_s * pb.proc_w[:, None]


def process_residuals(traj: jnp.ndarray, theta: jnp.ndarray, pb: Problem) -> jnp.ndarray:
    """Whitened process residuals (T-1, m) of a path with physical globals ``theta`` (k,),
    zero across runs and padding (:meth:`AbstractProcessModel.pair_residual` per pair)."""
    proc = jax.vmap(
        lambda x0, x1, u0, u1, *args: pb.process.pair_residual(
            x0, x1, u0, u1, theta, pb.consts, *args)
    )(traj[:-1], traj[1:], pb.inputs[:-1], pb.inputs[1:], *pb.process.pair_args(pb.dt))
    return proc * pb.proc_w[:, None]


def cost(y: dict[str, jnp.ndarray], pb: Problem) -> jnp.ndarray:
    """Half the sum of squared whitened residuals."""
    r = residuals(y, pb)
    return 0.5 * sum(jnp.sum(v * v) for v in jax.tree_util.tree_leaves(r))
