"""Flight-test exports (CSV, MATLAB .mat) -> bags on the estimator's input topics.

The layer above the core that turns a table of recorded channels into the
contract's four input topics: :mod:`.mapping` loads the column-to-channel map
(MAP.yaml), :mod:`.readers` reads the table, :mod:`.convert` converts units and
axes and builds the messages, :mod:`.cli` is ``flight-state-estimator import``.
No rclpy here. See docs/guide/import.md.
"""

from __future__ import annotations

from .mapping import ImporterError, ImportMap, load_map

__all__ = ["ImportMap", "ImporterError", "load_map"]
