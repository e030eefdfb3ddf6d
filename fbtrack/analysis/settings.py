"""The ``[analyse]`` table of the experiment file: what the report's tables and figures are
computed with, checked like every stage's settings (unknown keys and values out of range are
errors naming the key and the file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.analysis.air import (
    DEFAULT_HUMIDITY_SD,
    DEFAULT_PRESSURE_SD,
    DEFAULT_TEMPERATURE_SD,
)
from fbtrack.config import settings_from_table

__all__ = ["AnalyseSettings"]


def _heights(value: Any) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 0 or not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"must be a list of positive heights (m), got {value!r}")
    return tuple(float(h) for h in arr)


@dataclass(frozen=True)
class AnalyseSettings:
    """``[analyse]``.

    ``min_phase_duration``: s; a phase run shorter than this is merged into its neighbours.
    ``top_reference_z``: m; the height the paper's top-view reconstruction assumes where no
    side view sees the brand (the baseline only).
    ``spotting_release_heights``: m; the release heights of the spotting table's travel
    distances (empty: twelve heights up to 1.25 times the viable fall height).
    ``air_temperature_sd`` (K), ``air_pressure_sd`` (Pa), ``air_humidity_sd`` (fraction
    0..1): 1-sigma accuracy of the environment log's sensors, for the air density's
    uncertainty (default: the CS215 / CS100 datasheets' accuracy as rectangular 1-sigma,
    :mod:`fbtrack.analysis.air`).
    """

    min_phase_duration: float = 0.5
    top_reference_z: float = 1.0
    spotting_release_heights: tuple[float, ...] = ()
    air_temperature_sd: float = DEFAULT_TEMPERATURE_SD
    air_pressure_sd: float = DEFAULT_PRESSURE_SD
    air_humidity_sd: float = DEFAULT_HUMIDITY_SD

    @classmethod
    def from_table(cls, table: dict[str, Any] | None, path: str | Path | None = None
                   ) -> AnalyseSettings:
        """From the experiment file's ``[analyse]`` table (None: the defaults)."""
        return cls(**settings_from_table(cls, table, "analyse", path,
                                         custom={"spotting_release_heights": _heights}))
