"""The pose filter of the arm pipeline: phone pose samples in, smoothed target pose out (constant
acceleration plus a tremor model, gating, dropouts: the method is :mod:`.pose_filter`'s docstring).

The package: :mod:`.schema` (:class:`FilterConfig`, the presets in ``filters/``), :mod:`.results`
(statuses, updates, estimates), :mod:`.pose_filter` (:class:`PoseFilter`).
"""

from .pose_filter import PoseFilter
from .results import FilterEstimate, FilterStatus, FilterUpdate, GateReason
from .schema import FILTERS_DIR, FilterConfig

__all__ = ["FILTERS_DIR", "FilterConfig", "FilterEstimate", "FilterStatus", "FilterUpdate", "GateReason", "PoseFilter"]
