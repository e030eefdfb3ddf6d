"""The twin's appearance models (issue 12): every flame model puts its light above the body in
the side views (the flow carries flame, smoke and sparks downstream, up), the body shapes are
drawn inside their truth box, and the truth stays the body's centre projected."""

from __future__ import annotations

import numpy as np
import pytest
from appearance_setup import body_state

from fbtrack.errors import InputError
from fbtrack.synth.appearance import (
    APPEARANCES,
    HELD_OUT_APPEARANCE,
    BodyRenderer,
    appearance_for_preset,
    parse_appearance,
    silhouette_points,
)


def _draw(setup, cam: str, appearance: str, state: dict, t: float = 0.3):
    tunnel, rig, scenes = setup
    app = appearance_for_preset("standard", appearance)
    body = BodyRenderer(rig[cam], tunnel, scenes[cam], app, "slab", seed=5)
    bg = scenes[cam].background(1.0)
    frame = bg.copy()
    times = t + np.linspace(-0.006, 0.006, app.blur_samples)
    body.draw(frame, [state] * app.blur_samples, times, 1.0, ghosts=False)
    return frame.astype(float), bg.astype(float), body, rig[cam]


def test_names_and_the_held_out_one():
    assert HELD_OUT_APPEARANCE == "twig" and "tuft" in APPEARANCES
    assert parse_appearance("splat/bark") == ("splat", "bark")
    assert parse_appearance("twin") == ("twin", "slab")
    with pytest.raises(InputError):
        parse_appearance("candle")
    with pytest.raises(InputError):
        parse_appearance("splat/cube")
    # The reference sphere keeps its painted look whatever the appearance.
    assert appearance_for_preset("reference", "plume").flame_model == "twin"


@pytest.mark.parametrize("appearance", ["twin", "splat", "plume"])
@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_light_lies_above_the_body(setup, appearance, cam):
    """The brightest added light of a flaming body is above (smaller v than) the projected
    centre, by more than the body's own half-extent for the splat and plume flames."""
    for seed in range(3):
        st = body_state(seed, 1.0, 0.0, "flaming")
        frame, bg, body, camera = _draw(setup, cam, appearance, st)
        added = (frame - bg).sum(axis=2)
        uv = camera.project(st["position"][None])[0]
        rows, cols = np.nonzero(added >= np.percentile(added[added > 30], 90))
        assert len(rows) > 5
        k = camera.pixels_per_metre(st["position"])
        above = uv[1] - np.median(rows)
        assert above > 0.02 * k, (appearance, cam, seed, above)
        if appearance != "twin":
            # Well above: beyond the mean half-extent of a tumbling body along the flow
            # (0.033 m for these dims, filters.upstream_edge_offset).
            assert above > 0.04 * k, (appearance, cam, seed, above)
        assert abs(np.median(cols) - uv[0]) < 0.08 * k


@pytest.mark.parametrize("shape", ["cylinder", "bark"])
def test_body_shapes_lie_in_their_silhouette_box(setup, shape):
    """A glowing body of another shape changes the picture inside its silhouette's box (a bark
    strip: the hull of its facets), and its pixels centre near the projected centre."""
    for seed in range(3):
        st = body_state(seed, 0.0, 0.6, "glowing")
        frame, bg, body, camera = _draw(setup, "front", f"splat/{shape}", st)
        assert body.shape == shape
        changed = np.abs(frame - bg).max(axis=2) > 12
        rows, cols = np.nonzero(changed)
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], shape,
                                               camera.centre))
        assert cols.min() >= sil[:, 0].min() - 2 and cols.max() <= sil[:, 0].max() + 2
        assert rows.min() >= sil[:, 1].min() - 2 and rows.max() <= sil[:, 1].max() + 2
        uv = camera.project(st["position"][None])[0]
        size = max(np.ptp(sil[:, 0]), np.ptp(sil[:, 1]))
        assert np.hypot(cols.mean() - uv[0], rows.mean() - uv[1]) < 0.25 * size


def test_plume_smoke_and_sparks_go_downstream(setup):
    """The plume's smoke dims or tints the wall above the flame tip, never below the body."""
    st = body_state(1, 1.0, 0.0, "flaming")
    frame, bg, _, camera = _draw(setup, "left", "plume", st)
    diff = np.abs(frame - bg).max(axis=2)
    uv = camera.project(st["position"][None])[0]
    k = camera.pixels_per_metre(st["position"])
    rows = np.nonzero(diff > 6)[0]
    assert rows.min() < uv[1] - 0.2 * k            # light or smoke 0.2 m above
    assert rows.max() < uv[1] + 0.08 * k           # nothing beyond the body's size below
