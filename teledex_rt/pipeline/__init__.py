"""The arm pipeline: samples -> filter -> mapping -> trajectory -> IK -> joint command.

:class:`Pipeline` is clock-free: samples and link events are fed in order
(:meth:`on_sample`, :meth:`on_event`) and :meth:`tick` is called at control
rate with the tick's time. Live, the loop passes the wall clock; in replay it
passes trace time, so a replayed trace gives bit-identical output.

The supervisor is part of it: states ``idle`` (not engaged, at rest),
``tracking`` and ``hold`` (braking to rest within the limits, then holding).
Stale stream, disconnect, deadman release and gated tracking jumps lead to
``hold``; recovery re-anchors the mapping, so resuming never jumps.

The package: :mod:`.core` (:class:`Pipeline`), :mod:`.supervisor` (states, reasons, the transition
table), :mod:`.operator` (operator modes), :mod:`.tick` (a tick's output, the counters).
"""

from .core import Pipeline
from .operator import OperatorModes
from .supervisor import FRAME_PERIOD, HALT, TARGET_STEP, TRANSITIONS, Reason, Status
from .tick import Counters, Tick, Timings, rotation_to_quat_wxyz

__all__ = ["Counters", "FRAME_PERIOD", "HALT", "OperatorModes", "Pipeline", "Reason", "Status", "TARGET_STEP",
           "TRANSITIONS", "Tick", "Timings", "rotation_to_quat_wxyz"]
