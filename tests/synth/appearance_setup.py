"""Shared set-up of the appearance tests (tests/synth/test_appearance_*.py): the tunnel, a
scaled rig and the front and left cameras' scenes (seed 3), a body state near the section's
centre, and a look's body renderer. The ``setup`` fixture (tests/synth/conftest.py) builds the
first once per test module."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.appearance import BodyRenderer, appearance_for_preset, quaternion_matrix
from fbtrack.synth.scene import build_scene

#: The test body's size (m): length, width, thickness.
DIMS = np.array([0.10, 0.05, 0.03])


def appearance_setup(rig_scale: float) -> tuple:
    """(tunnel, rig scaled by ``rig_scale``, {"front", "left": scene at seed 3})."""
    tunnel = load_tunnel()
    rig = load_rig().scaled(rig_scale)
    scenes = {c: build_scene(tunnel, rig[c], seed=3) for c in ("front", "left")}
    return tunnel, rig, scenes


def body_state(seed: int, flame: float, glow: float, phase: str, dims=DIMS) -> dict:
    """A body state within 3 cm of (0, 0, 1) m in a random attitude (both from ``seed``), with
    its flame and glow levels, phase and dims (m, copied)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return {"position": np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.03, 0.03, 3),
            "R": quaternion_matrix(q / np.linalg.norm(q))[0], "dims": np.array(dims, float),
            "flame": flame, "glow": glow, "phase": phase}


def look_renderer(setup: tuple, look: str, cam: str, seed: int = 5, preset: str = "standard",
                  **changes) -> BodyRenderer:
    """The body renderer of ``look`` (a slab) for camera ``cam`` of ``setup``, with the
    preset's appearance settings and any ``changes`` to them."""
    tunnel, rig, scenes = setup
    app = replace(appearance_for_preset(preset, look), **changes)
    return BodyRenderer(rig[cam], tunnel, scenes[cam], app, "slab", seed=seed)
