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


def out_file(field: str, path: str, new: bool = True, what: str = "outputs") -> str:
    """An output file's path, checked where it enters: its folder exists, it is not a folder, and (``new``)
    it does not exist yet: no command overwrites a file that may hold someone's data (``what`` names them).

    Raises:
        ConfigError: naming ``field``, the path and what is allowed.
    """
    import os

    from .errors import ConfigError

    if os.path.isdir(path):
        raise ConfigError(field, path, "a file path (this is a folder)")
    if new and os.path.exists(path):
        raise ConfigError(field, path, f"a file that does not exist yet ({what} are never overwritten)")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ConfigError(field, path, f"a path in an existing folder ({parent} does not exist)")
    return path


#: ``--replace``'s help, the same in every command with an output folder (``demo``, ``bench``, ``hardware
#: build``): ``files`` names the command's own files
REPLACE_HELP = ("write into a non-empty --out folder: only the command's own files ({files}) are overwritten; "
                "nothing else in it is touched or deleted")


def out_folder(field: str, path: str, replace: bool = False, parents: bool = False,
               flag: str = "--replace") -> str:
    """An output folder, checked where it enters (before any heavy work): not a file; its parent exists
    (``parents``: any missing parents are made with it); and empty or missing, unless ``replace``: no
    command writes into a folder that holds something. With ``replace`` (the command's ``flag``) the
    command writes into it anyway: the files of the same names as its own outputs are overwritten, nothing
    else in the folder is touched or deleted.

    Raises:
        ConfigError: naming ``field``, the path and what is allowed.
    """
    import os

    from .errors import ConfigError

    if os.path.exists(path) and not os.path.isdir(path):
        raise ConfigError(field, path, "a folder (this is a file)")
    parent = os.path.dirname(os.path.abspath(path))
    if not parents and not os.path.isdir(parent):
        raise ConfigError(field, path, f"a folder in an existing folder ({parent} does not exist)")
    above = parent
    while parents and not os.path.exists(above) and os.path.dirname(above) != above:
        above = os.path.dirname(above)  # the nearest existing folder above: the missing ones are made in it
    if not os.path.isdir(above):
        raise ConfigError(field, path, f"a folder under folders ({above} is a file)")
    if not replace and os.path.isdir(path):
        try:
            held = sorted(os.listdir(path))
        except OSError as exc:
            raise ConfigError(field, path, f"a folder that can be read ({exc.strerror})") from None
        if held:
            raise ConfigError(field, path, f"an empty or new folder (this one holds {len(held)} "
                                           f"{'entry' if len(held) == 1 else 'entries'}, e.g. "
                                           f"{held[0]!r}: never overwritten; {flag} writes into it anyway, "
                                           "overwriting only this command's own files and deleting nothing)")
    return path
