"""Demonstration recording: episodes from the phone into crash-safe robomimic HDF5, replay, export.

See ``docs/recording.md``. Main pieces: :class:`DemoFile` (storage), :class:`Recorder` (the tick
loop's recording side), :class:`OperatorActions` (buttons), :class:`Haptics`, :func:`replay_episode`.
"""

import importlib

_WHERE = {"DemoFile": "episodes", "DiskFullError": "episodes", "EpisodeLayout": "episodes",
          "FileLockedError": "episodes", "RecordingError": "episodes", "recover": "episodes", "Haptics": "haptics",
          "KeyboardInput": "operator", "OperatorActions": "operator", "RecordSettings": "settings"}


def __getattr__(name: str):
    """Lazy: ``import teledex_rt.record.cli`` (the CLI's parser) loads no h5py, no pipeline."""
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DemoFile", "DiskFullError", "EpisodeLayout", "FileLockedError", "RecordingError", "recover",
           "Haptics", "KeyboardInput", "OperatorActions", "RecordSettings"]
