"""The arm pipeline: samples -> filter -> mapping -> trajectory -> IK -> joint command, clock-free, with
its supervisor (how it runs, live and in replay: :mod:`.core`'s docstring).

The package: :mod:`.core` (:class:`Pipeline`), :mod:`.supervisor` (states, reasons, the transition
table), :mod:`.operator` (operator modes), :mod:`.tick` (a tick's output, the counters).
"""

from .core import Pipeline
from .operator import OperatorModes
from .supervisor import FRAME_PERIOD, HALT, TARGET_STEP, TRANSITIONS, Reason, Status
from .tick import Counters, Tick, Timings, rotation_to_quat_wxyz

__all__ = ["Counters", "FRAME_PERIOD", "HALT", "OperatorModes", "Pipeline", "Reason", "Status", "TARGET_STEP",
           "TRANSITIONS", "Tick", "Timings", "rotation_to_quat_wxyz"]
