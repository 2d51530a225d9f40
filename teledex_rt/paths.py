"""Where the files beside the package are: ``controllers/``, ``filters/``, ``benchmarks/``.

In a checkout (and an editable install) they sit next to ``teledex_rt/``; a wheel carries them inside
the package as ``teledex_rt/controllers`` etc. (pyproject's package-dir mapping). The copy inside the
package wins, so an installed wheel never reads an unrelated folder of the same name next to it.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def resource_dir(name: str) -> Path:
    """The folder ``name`` (``"controllers"``, ``"filters"``, ``"benchmarks"``) of this installation."""
    inside = _HERE / name
    return inside if inside.is_dir() else _HERE.parent / name


#: The real hand recordings shipped in ``teledex_rt/data`` (one video of a human right hand, 621 frames
#: at 30 fps, from dex-retargeting, MIT; see data/README.md): ``"world"`` is MediaPipe's world landmarks
#: (camera axes, what the app sends), ``"wrist"`` the same hand in the MANO wrist frame.
HAND_SEQUENCES = {"world": "human_hand_world_landmarks.npy", "wrist": "human_joint_right.npy"}


def data_file(name: str) -> Path:
    """A file shipped in the package's ``data/`` folder (the bundled trace, the hand recordings)."""
    return _HERE / "data" / name


def hand_sequence(kind: str = "world"):
    """One of :data:`HAND_SEQUENCES` as a float64 array (621, 21, 3) [m]."""
    import numpy as np

    if kind not in HAND_SEQUENCES:
        raise ValueError(f"hand sequence {kind!r}: allowed {sorted(HAND_SEQUENCES)}")
    return np.load(data_file(HAND_SEQUENCES[kind]))
