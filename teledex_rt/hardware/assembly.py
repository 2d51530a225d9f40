"""The assembled mount: the four parts placed in the assembly frame M, plus the phone body.

``assemble(params)`` builds every part (build123d) and returns an :class:`Assembly`; its
``placed(name)`` gives a part's solid in M, ``phone_box()`` the phone as a solid in M, and
``interference()`` the boolean intersection volume of every pair (parts and phone).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field


from .layout import Layout, layout, phone_size
from .params import MountParams
from .parts import BUILDERS, PART_NAMES, Part, location, require_cad

__all__ = ["Assembly", "assemble"]

log = logging.getLogger(__name__)


@dataclass
class Assembly:
    params: MountParams
    layout: Layout
    parts: dict[str, Part]
    _placed: dict = field(default_factory=dict, repr=False)

    def placed(self, name: str):
        """Part ``name``'s solid in the assembly frame M [mm]."""
        if name not in self._placed:
            part = self.parts[name]
            self._placed[name] = part.solid.moved(location(part.placement))
        return self._placed[name]

    def phone_box(self):
        """The phone body (a box of the phone's size) in M, resting on the pocket floor, centred."""
        bd = require_cad()
        w, l_, t = phone_size(self.params)
        return bd.Box(w, l_, t).moved(location(self.layout.T_MB))

    def interference(self) -> dict[tuple[str, str], float]:
        """Intersection volume [mm^3] of every pair of parts and of each part with the phone."""
        solids = {n: self.placed(n) for n in PART_NAMES}
        solids["phone"] = self.phone_box()
        out = {}
        for a, b in itertools.combinations(solids, 2):
            inter = solids[a] & solids[b]
            out[(a, b)] = float(sum(s.volume for s in inter.solids())) if inter is not None else 0.0
        return out


def assemble(params: MountParams, names=PART_NAMES) -> Assembly:
    """Build the parts ``names`` for ``params``."""
    lay = layout(params)
    parts = {}
    for n in names:
        parts[n] = BUILDERS[n](lay)
        log.debug("built %s: %.0f mm^3", n, parts[n].solid.volume)
    return Assembly(params, lay, parts)
