"""The stated envelope of frames seen by fewer than two cameras (quantities.widen_unobserved):
positions along the one camera's ray, and velocities: the depth's rate is not observed."""

import numpy as np
import pandas as pd

from fbtrack.estimate.quantities import widen_unobserved

COLS = ("x", "y", "z", "vx", "vy", "vz", "speed")


class _NoDerived:
    """A process model without v_T or an air speed (what the ballistic model does here)."""

    def widen_derived(self, *args):
        return None


def _table(x):
    T = len(x)
    v = x[:, 3:6]
    vals = {"x": x[:, 0], "y": x[:, 1], "z": x[:, 2], "vx": v[:, 0], "vy": v[:, 1],
            "vz": v[:, 2], "speed": np.linalg.norm(v, axis=1)}
    out = {"time": np.arange(T) / 30.0}
    for n in COLS:
        for s, d in (("_lo90", -0.001), ("_hi90", 0.001), ("_lo95", -0.0012), ("_hi95", 0.0012)):
            out[n + s] = vals[n] + d
        out[n] = vals[n]
    return pd.DataFrame(out)


def test_velocity_envelope_along_the_ray_and_the_box():
    """Frames 0-9 two views, 10-14 the top camera alone (ray along -z), 15-19 none; the largest
    two-view speed 0.4 m/s gives v_bound 0.6 m/s: one view widens v_z to the mode +- 0.6 m/s
    and leaves v_x, v_y; no view widens every component by 0.6 m/s; speed intervals hold the
    norm of every velocity in the envelope; two-view frames are untouched."""
    T = 20
    x = np.zeros((T, 6))
    x[:, 2] = 1.0
    x[:, 3:6] = [0.1, -0.2, 0.3]                    # |v| = 0.374; 1.5 x 0.4 below
    x[3, 3:6] = [0.0, 0.0, 0.4]                     # the largest two-view speed: 0.4
    views = np.array([2] * 10 + [1] * 5 + [0] * 5)
    ray = np.tile([0.0, 0.0, -1.0], (T, 1))
    consts = np.array([2.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    tab = _table(x)
    out = widen_unobserved(tab, x, views, ray, tab["time"].to_numpy(), consts, 4.0,
                           np.zeros((T, 0)), np.zeros(1), _NoDerived())
    vb = 1.5 * 0.4
    pd.testing.assert_frame_equal(out.iloc[:10], tab.iloc[:10])
    one, none = slice(10, 15), slice(15, 20)
    np.testing.assert_allclose(out["vz_lo90"][one], 0.3 - vb)
    np.testing.assert_allclose(out["vz_hi95"][one], 0.3 + vb)
    np.testing.assert_allclose(out["vx_lo90"][one], tab["vx_lo90"][one])  # seen across the ray
    for n, m in (("vx", 0.1), ("vy", -0.2), ("vz", 0.3)):
        np.testing.assert_allclose(out[f"{n}_lo90"][none], m - vb)
        np.testing.assert_allclose(out[f"{n}_hi90"][none], m + vb)
    # Speeds: one view, |(0.1, -0.2, 0.3 + l vb)| over l in [-1, 1]: from 0.2236 to 0.9274.
    np.testing.assert_allclose(out["speed_lo90"][one], np.hypot(0.1, 0.2), atol=0.02)
    np.testing.assert_allclose(out["speed_hi90"][one], np.linalg.norm([0.1, 0.2, 0.9]))
    # No view: down to 0 (the box holds the origin), up to the far corner of the box.
    np.testing.assert_allclose(out["speed_lo90"][none], 0.0)
    assert np.all(out["speed_hi90"][none] >= np.linalg.norm([0.7, 0.8, 0.9]) - 1e-9)
