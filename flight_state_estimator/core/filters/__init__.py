"""Generic state-and-parameter filters (pure numpy; no aircraft, no ROS).

``make_filter(name, z0, P0, process, measurement, n_state, gate_sigma=5.0)`` with
name in :data:`FILTER_NAMES`:

- ``"joint"``: the paper's method (eqs. 10-18), covariance form;
- ``"joint_ud"``: the same method, U-D factorized (Bierman + Thornton MWGS);
- ``"ekf"``: Jazwinski's augmented EKF (the baseline).
"""

from __future__ import annotations

import numpy as np

from .base import Filter, MeasurementModel, ProcessModel, UpdateResult
from .ekf import AugmentedEKF
from .joint import JointFilter
from .joint_ud import JointUDFilter

__all__ = [
    "FILTERS",
    "FILTER_NAMES",
    "AugmentedEKF",
    "Filter",
    "JointFilter",
    "JointUDFilter",
    "MeasurementModel",
    "ProcessModel",
    "UpdateResult",
    "make_filter",
]

FILTERS: dict[str, type[Filter]] = {
    "joint": JointFilter,
    "joint_ud": JointUDFilter,
    "ekf": AugmentedEKF,
}
FILTER_NAMES: tuple[str, ...] = tuple(FILTERS)


def make_filter(
    name: str,
    z0: np.ndarray,
    P0: np.ndarray,
    process: ProcessModel,
    measurement: MeasurementModel,
    n_state: int,
    *,
    gate_sigma: float = 5.0,
) -> Filter:
    """Build the filter called ``name`` (one of FILTER_NAMES)."""
    try:
        cls = FILTERS[name]
    except KeyError:
        raise ValueError(f"unknown filter {name!r}; expected one of {FILTER_NAMES}") from None
    return cls(z0, P0, process, measurement, n_state, gate_sigma=gate_sigma)
