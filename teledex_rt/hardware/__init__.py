"""A parametric, printable wrist-mounted phone mount whose geometry the software knows.

Four parts, as in the TeleDex paper: wrist adapter (saddle with strap slots), wrist mount,
linking element, phone mount; generated from :class:`MountParams` (wrist circumference, phone
size, camera distance and tilt, screw size with heat-set inserts or nut pockets, strap width,
wall thickness), checked, and exported as STL/STEP with an assembly guide and the phone -> hand
transform T_PH the mount implies (``t_ph.toml`` for a controller's ``[mapping]``).

CAD library: **build123d** (chosen over CadQuery): actively maintained, pip-installable wheels
that bring OpenCascade (OCP) along, a pure-Python API over OpenCascade's exact B-rep kernel
(exact STEP export, valid closed solids for STL), and both an algebra mode (used here: solids are
values, ``a - b``) and a builder mode. It is an optional dependency: ``pip install
"teledex-rt[hardware]"``. :mod:`.params`, :mod:`.layout` and :mod:`.tph` import without it, so the
runtime reads a mount's T_PH (or a committed ``hardware/stl/<preset>/t_ph.toml``) with numpy only;
:mod:`.parts`, :mod:`.assembly` and :mod:`.build` import build123d lazily and raise
:class:`~teledex_rt.errors.TeledexError` naming the fix when it is missing.
"""

from .layout import Layout, layout
from .params import DEFAULT_PRESET, PHONES, WRISTS, MountParams, presets
from .tph import load_t_ph, t_ph, t_ph_toml

__all__ = ["MountParams", "presets", "DEFAULT_PRESET", "PHONES", "WRISTS", "Layout", "layout",
           "t_ph", "t_ph_toml", "load_t_ph", "build"]


def build(*args, **kwargs):
    """:func:`teledex_rt.hardware.build.build` (imported lazily: needs build123d)."""
    from .build import build as _build

    return _build(*args, **kwargs)
