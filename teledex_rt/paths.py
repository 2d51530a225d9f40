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
