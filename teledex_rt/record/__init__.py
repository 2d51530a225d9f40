"""Demonstration recording: episodes from the phone into crash-safe robomimic HDF5, replay, export.

See ``docs/recording.md``. Main pieces: :class:`DemoFile` (storage), :class:`Recorder` (the tick
loop's recording side), :class:`OperatorActions` (buttons), :class:`Haptics`, :func:`replay_episode`.
"""

from .episodes import DemoFile, DiskFullError, EpisodeLayout, FileLockedError, RecordingError, recover
from .haptics import Haptics
from .operator import KeyboardInput, OperatorActions
from .settings import RecordSettings

__all__ = ["DemoFile", "DiskFullError", "EpisodeLayout", "FileLockedError", "RecordingError", "recover",
           "Haptics", "KeyboardInput", "OperatorActions", "RecordSettings"]
