"""Fixtures of the twin's tests (tests/synth)."""

from __future__ import annotations

import pytest
from appearance_setup import appearance_setup


@pytest.fixture(scope="module")
def setup(request):
    """(tunnel, rig, {"front", "left": scene}) built once per module, the rig scaled by the
    module's ``RIG_SCALE`` (0.25 where it names none): see appearance_setup.py."""
    return appearance_setup(getattr(request.module, "RIG_SCALE", 0.25))
