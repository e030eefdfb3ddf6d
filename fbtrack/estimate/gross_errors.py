"""Several starts for the gross-error mixture: which cameras' detections are of the body?

Under the gross-error mixture (``[estimate] robust = "mixture"``, :func:`.model.mixture_scale`)
every detection is of the body or, with a rate learnt per run and camera, of something else. Where
one camera's detector follows another blob for many frames (a ghost at the brand's old place, a
patch of smoke, a reflection), the likelihood has several modes: the path that believes that
camera and calls the others' detections gross, and the path that believes the others. A local
solver keeps whichever its start was nearer. So when a camera's learnt rate is high (above
:data:`MULTISTART_RATE`), the fit is started again from the path fitted without each camera in
turn, each start's noise scales are re-learnt by a few EM steps, and the start with the highest
Laplace marginal likelihood is kept; the notes say which and by how much, and a margin under
:data:`CLOSE_CALL` nats is reported as a mode the data barely decide.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import numpy as np

from fbtrack.estimate.laplace import laplace
from fbtrack.estimate.model import Problem
from fbtrack.estimate.noise import NoiseFit, estimate_noise, log_marginal

__all__ = ["MULTISTART_RATE", "CLOSE_CALL", "mixture_starts"]

#: A camera whose learnt gross-error rate exceeds this (in any run) triggers the starts without
#: each camera: below it, a few stray detections, which the mixture sets aside without a
#: second mode worth a search.
MULTISTART_RATE = 0.15
#: Two starts whose log marginal likelihoods differ by less than this (nats) are a close call:
#: the Bayes factor is under e^3 (about 20 to 1), reported.
CLOSE_CALL = 3.0
#: EM steps per start before the starts are compared (the winner's scales are then learnt to
#: convergence by the fit's own noise EM).
START_EM_STEPS = 6


def mixture_starts(pb: Problem, y: dict, solve: Callable, camera_labels: list[str],
                   update_log_vt: bool = True,
                   progress: Callable[[str], None] | None = None
                   ) -> tuple[NoiseFit, list[str], dict]:
    """The best of several starts of the mixture fit: (its short noise fit, notes, info).

    ``pb`` the problem with the mixture on (``pb.out_pi``), ``y`` its MAP, ``solve(pb, y0)`` the
    MAP solver, ``camera_labels`` (C,) the cameras' names. The first start is ``y`` itself; if
    any camera's learnt rate exceeds :data:`MULTISTART_RATE`, one more start per camera with
    detections: the MAP without that camera (its detections masked), then all cameras again
    from there. ``info`` holds each start's log marginal likelihood and the one kept.
    """
    def short_fit(p: Problem, y0: dict) -> tuple[NoiseFit, float]:
        nf = estimate_noise(p, y0, solve, START_EM_STEPS, update_log_vt=update_log_vt, tol=0.05)
        return nf, float(log_marginal(nf.pb, laplace(nf.res.y, nf.pb)))

    nf0, l0 = short_fit(pb, y)
    rates = np.asarray(nf0.pb.out_pi, float)
    info: dict = {"starts": {"all cameras": l0}, "kept": "all cameras"}
    if not rates.max() > MULTISTART_RATE:
        return nf0, [], info
    mask = np.asarray(pb.mask)
    best = ("all cameras", l0, nf0)
    for c, name in enumerate(camera_labels):
        if not mask[:, c].any():
            continue
        if progress is not None:
            progress(f"gross errors: a start without camera {name}")
        without = eqx.tree_at(lambda p: p.mask, nf0.pb, nf0.pb.mask.at[:, c].set(0.0))
        r = solve(without, nf0.res.y)
        nf, lml = short_fit(nf0.pb, r.y)
        label = f"without camera {name}"
        info["starts"][label] = lml
        if np.isfinite(lml) and lml > best[1]:
            best = (label, lml, nf)
    info["kept"] = best[0]
    high = ", ".join(f"{camera_labels[c]} {rates[:, c].max():.0%}"
                     for c in range(rates.shape[1]) if rates[:, c].max() > MULTISTART_RATE)
    others = sorted((v for k, v in info["starts"].items() if k != best[0]), reverse=True)
    margin = best[1] - others[0] if others else float("inf")
    notes = [f"gross-error rates high ({high}): the fit was started again without each camera "
             f"and the start '{best[0]}' kept (log marginal likelihood {margin:.1f} nats above "
             "the next)"]
    if margin < CLOSE_CALL:
        notes.append(f"which cameras see the body is a close call (starts within {margin:.1f} "
                     f"nats, under {CLOSE_CALL:g}): another reading of the detections is "
                     "nearly as likely, and the intervals do not include it; check the "
                     "residuals (residuals.csv)")
    return best[2], notes, info
