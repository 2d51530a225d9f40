"""The four printable parts as build123d solids, each in its own print frame.

Each builder returns a :class:`Part`: the solid in its PRINT frame (its flat face on the
plate at z = 0, z >= 0, no large unsupported overhangs) and ``placement``, the 4x4 transform
print frame -> assembly frame M (see :mod:`.layout`). Parts are modelled in their natural frame
(M for the wrist adapter, wrist mount and link; the phone body frame B for the phone mount),
then moved into the print frame.

build123d is imported lazily: importing this module needs numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import TeledexError
from .layout import SADDLE_HALF_ANGLE, Layout, transform

__all__ = ["Part", "PART_NAMES", "wrist_adapter", "wrist_mount", "linking_element", "phone_mount", "require_cad"]

PART_NAMES = ("wrist_adapter", "wrist_mount", "linking_element", "phone_mount")


class CadMissingError(TeledexError, ImportError):
    """build123d is not installed."""


def require_cad():
    """Import build123d, or raise :class:`CadMissingError` naming the fix."""
    try:
        import build123d
    except ImportError as exc:
        raise CadMissingError(
            f"building the mount needs the CAD library build123d ({exc}); install it with "
            'pip install "teledex-rt[hardware]" (the committed STL files in hardware/stl/ need no CAD library)'
        ) from None
    return build123d


@dataclass
class Part:
    """One printable part."""

    name: str
    solid: Any  #: build123d Solid in the print frame [mm]
    placement: np.ndarray  #: 4x4, print frame -> assembly frame M [mm]


def location(T: np.ndarray):
    """A build123d Location from a 4x4 rigid transform."""
    bd = require_cad()
    from OCP.gp import gp_Trsf

    t = gp_Trsf()
    t.SetValues(*[float(T[i, j]) for i in range(3) for j in range(4)])
    return bd.Location(t)


def _frame_z(origin, z_axis) -> np.ndarray:
    """A transform whose z axis is ``z_axis`` at ``origin``."""
    z = np.asarray(z_axis, float) / np.linalg.norm(z_axis)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return transform(np.column_stack([x, np.cross(z, x), z]), origin)


def _cyl(r: float, p0, p1):
    """Cylinder of radius r from point p0 to p1."""
    bd = require_cad()
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    h = float(np.linalg.norm(p1 - p0))
    c = bd.Cylinder(r, h, align=(bd.Align.CENTER, bd.Align.CENTER, bd.Align.MIN))
    return c.moved(location(_frame_z(p0, p1 - p0)))


def _hex(af: float, p0, p1):
    """Hexagonal prism (width across flats af) from p0 to p1."""
    bd = require_cad()
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    h = float(np.linalg.norm(p1 - p0))
    prism = bd.extrude(bd.RegularPolygon(af / math.sqrt(3), 6), amount=h)
    return prism.moved(location(_frame_z(p0, p1 - p0)))


def _box(x0, x1, y0, y1, z0, z1):
    bd = require_cad()
    return bd.Pos(x0, y0, z0) * bd.Box(x1 - x0, y1 - y0, z1 - z0, align=(bd.Align.MIN,) * 3)


def _single(shape, name: str):
    """The one solid of a boolean result (a part must be one closed solid)."""
    solids = shape.solids()
    if len(solids) != 1:
        raise TeledexError(f"{name}: the model fell apart into {len(solids)} solids (parameters out of a sane range?)")
    return solids[0]


def _insert_cut(lay: Layout, p_face, inward, depth_total: float):
    """Insert pocket from the mating face plus a clearance hole for the screw tip, ``depth_total`` deep."""
    s = lay.screw
    p0, n = np.asarray(p_face, float), np.asarray(inward, float) / np.linalg.norm(inward)
    cut = _cyl(s.insert_hole / 2, p0 - n, p0 + n * (s.insert_len + 0.5))
    return cut + _cyl(s.clearance / 2, p0 - n, p0 + n * (depth_total + 1.0))


def _nut_cut(lay: Layout, p_face, inward, depth_total: float, far_face=None):
    """Clearance hole through ``depth_total`` plus a hex nut pocket ending ``depth_total`` from the face
    (or at ``far_face`` distance) on the far side."""
    s = lay.screw
    p0, n = np.asarray(p_face, float), np.asarray(inward, float) / np.linalg.norm(inward)
    far = depth_total if far_face is None else far_face
    cut = _cyl(s.clearance / 2, p0 - n, p0 + n * (depth_total + 1.0))
    return cut + _hex(s.nut_af + 0.3, p0 + n * (far - s.nut_h - 0.4), p0 + n * (far + 20.0))


def _thread_seat(lay: Layout, p_face, inward, depth: float):
    if lay.params.fastener == "insert":
        return _insert_cut(lay, p_face, inward, depth)
    return _nut_cut(lay, p_face, inward, depth)


def _clear_cb(lay: Layout, p_head, inward, depth: float):
    """Clearance hole through ``depth`` with a counterbore for the head at the face ``p_head``."""
    s = lay.screw
    p0, n = np.asarray(p_head, float), np.asarray(inward, float) / np.linalg.norm(inward)
    cut = _cyl(s.clearance / 2, p0 - n, p0 + n * (depth + 1.0))
    return cut + _cyl((s.head_d + 0.8) / 2, p0 - n, p0 + n * (s.head_h + 0.4))


# ---- 1. wrist adapter ----------------------------------------------------------------------------

def wrist_adapter(lay: Layout) -> Part:
    """Saddle on the dorsal forearm: a +-75 deg cylindrical shell (inner radius = forearm + padding),
    a strap slot on each side, a flat pad on top with 4 threaded seats for the wrist mount.

    Printed standing on its proximal end face (the forearm axis vertical): the cross-section is
    extruded along the print z, so nothing overhangs but the small horizontal holes and slot tops.
    """
    bd = require_cad()
    p, s = lay.params, lay.screw
    L, ri, ro = lay.length, lay.r_in, lay.r_out
    phi = math.radians(SADDLE_HALF_ANGLE)
    # cross-section in the M yz-plane (Plane.YZ: local u = y, v = z, normal +x)
    rb = 2.0 * ro
    fan = [(0.0, 0.0)] + [(rb * math.sin(a), rb * math.cos(a)) for a in np.linspace(-phi, phi, 13)]
    ring = bd.Circle(ro) - bd.Circle(ri)
    sector = ring & bd.Polygon(*fan, align=None)
    z_lo = math.sqrt(max(ro**2 - (lay.pad_width / 2) ** 2, 0.0)) - 2.0
    pad = bd.Pos(0, (z_lo + lay.pad_top) / 2) * bd.Rectangle(lay.pad_width, lay.pad_top - z_lo)
    section = (sector + pad) - bd.Circle(ri)
    body = bd.extrude(bd.Plane.YZ * section, amount=L / 2, both=True)
    # strap slots: radial through-slots, strap_width + clearance long (x), strap_thickness wide
    slot_len = p.strap_width + p.strap_clearance
    for sgn in (-1, 1):
        a = math.radians(lay.slot_angle) * sgn
        radial = np.array([0.0, math.sin(a), math.cos(a)])
        cutter = bd.Box(slot_len, p.strap_thickness, 4 * p.wall + 2)
        R = np.column_stack([[1.0, 0, 0], np.cross(radial, [1.0, 0, 0]), radial])
        body -= cutter.moved(location(transform(R, radial * (ri + ro) / 2)))
    # pad seats, screw axes along z, opening at the pad top
    depth = lay.pad_top - (ri - 5.0)
    for x, y in lay.pad_holes:
        top = (x, y, lay.pad_top)
        if p.fastener == "insert":
            body -= _insert_cut(lay, top, (0, 0, -1), depth)
        else:  # nut pocket from the inside of the saddle, its top 3 mm below the pad top
            body -= _cyl(s.clearance / 2, (x, y, lay.pad_top + 1), (x, y, 0.0))
            body -= _hex(s.nut_af + 0.3, (x, y, 0.0), (x, y, lay.pad_top - 3.0))
    solid = _single(body, "wrist_adapter")
    # print frame: x_p = y_M, y_p = z_M, z_p = x_M + L/2
    T_print = transform(np.array([[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0]]), [0, 0, L / 2])
    return Part("wrist_adapter", solid.moved(location(T_print)), np.linalg.inv(T_print))


# ---- 2. wrist mount ------------------------------------------------------------------------------

def wrist_mount(lay: Layout) -> Part:
    """Plate bolted onto the adapter pad (4 counterbored clearance holes matching the pad seats)
    with a vertical fin on the forearm's centre plane carrying the two link-joint seats.
    Printed plate-down as it sits on the arm."""
    L, w2 = lay.length, lay.pad_width / 2
    z0, z1 = lay.pad_top, lay.pad_top + lay.plate
    za = lay.joint_a[0][1]
    body = _box(-L / 2, L / 2, -w2, w2, z0, z1)
    body += _box(-L / 2, L / 2, -lay.fin / 2, lay.fin / 2, z1 - 0.5, za + lay.boss)
    for x, y in lay.pad_holes:
        body -= _clear_cb(lay, (x, y, z1), (0, 0, -1), lay.plate)
    for x, z in lay.joint_a:
        body -= _thread_seat(lay, (x, lay.fin / 2, z), (0, -1, 0), lay.fin)
    solid = _single(body, "wrist_mount")
    T_print = transform(np.eye(3), [0, 0, -z0])
    return Part("wrist_mount", solid.moved(location(T_print)), np.linalg.inv(T_print))


# ---- 3. linking element --------------------------------------------------------------------------

def linking_element(lay: Layout) -> Part:
    """Flat bar in the forearm's centre plane beside the two fins: a foot along the wrist mount's fin
    (2 screws), a strut up past the phone's low end, and a run along the phone mount's back fin
    (2 screws). Counterbored on its outer face; printed flat, counterbores up."""
    bd = require_cad()
    pts = [lay.joint_a[0], lay.joint_a[1], lay.bend, lay.joint_b[1]]  # (x, z) in M
    w = 2 * lay.boss
    shape = None
    for (xa, za), (xb, zb) in zip(pts[:-1], pts[1:]):
        dx, dz = xb - xa, zb - za
        slot = bd.SlotCenterToCenter(math.hypot(dx, dz), w, rotation=math.degrees(math.atan2(dz, dx)))
        slot = bd.Pos((xa + xb) / 2, (za + zb) / 2) * slot
        shape = slot if shape is None else shape + slot
    # 2D (u, v) = (x_M, z_M) -> extrude along +z_local, then map local z -> y_M
    bar = bd.extrude(shape, amount=lay.link_t)
    y0, y1 = lay.link_y0, lay.link_y0 + lay.link_t
    to_m = transform(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), [0, y1, 0])  # local z=0 -> y1
    body = bar.moved(location(to_m))
    for x, z in list(lay.joint_a) + list(lay.joint_b):
        body -= _clear_cb(lay, (x, y1, z), (0, -1, 0), lay.link_t)
    solid = _single(body, "linking_element")
    # print frame: x_p = x_M, y_p = -z_M, z_p = y_M - y0 (outer face with the counterbores up)
    T_print = transform(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), [0, 0, -y0])
    return Part("linking_element", solid.moved(location(T_print)), np.linalg.inv(T_print))


# ---- 4. phone mount ------------------------------------------------------------------------------

def pocket(lay: Layout) -> dict:
    """The phone pocket's inner extents in B [mm]: x0, x1 (side walls), y_closed (closed end wall),
    y_open (open end), z_floor, z_lip (underside of the lips)."""
    p = lay.params
    W, L, T, c = p.phone_width, p.phone_length, p.phone_thickness, p.phone_clearance
    return dict(x0=-W / 2 - c, x1=W / 2 + c, y_closed=L / 2 + c, y_open=-L / 2 - c, z_floor=-T / 2, z_lip=T / 2 + c)


def phone_mount(lay: Layout) -> Part:
    """Cradle for the phone: back plate, side walls with lips over the long edges, a closed end at
    the phone's top edge (no lip there: the front camera and screen stay clear), the open end at the
    port; a window through the back plate around the rear camera plateau; a fin on the back, in the
    forearm's centre plane like the wrist mount's fin, with the two link-joint seats. Printed standing on its closed end (the lips are then vertical walls)."""
    bd = require_cad()
    p = lay.params
    k = pocket(lay)
    w = p.wall
    zt = k["z_lip"] + p.lip_thickness
    body = _box(k["x0"] - w, k["x1"] + w, k["y_open"], k["y_closed"] + w, lay.back_z, zt)
    body -= _box(k["x0"], k["x1"], k["y_open"] - 1, k["y_closed"], k["z_floor"], k["z_lip"])
    ox = p.phone_width / 2 - p.lip_overlap
    body -= _box(-ox, ox, k["y_open"] - 1, k["y_closed"] + w + 1, k["z_lip"] - 0.01, zt + 1)
    x0, y0, x1, y1 = lay.window
    body -= _box(x0, x1, y0, y1, lay.back_z - 1, k["z_floor"] + 0.5)
    # fin: profile in the B yz-plane, 45 deg chamfer toward the closed end (the print's down side)
    (ya, yb), zb, r = lay.joint_b_yb, lay.joint_b_zb, lay.boss
    zmin = zb - r
    prof = [(yb - r, lay.back_z + 0.5), (yb - r, zmin), (ya + r, zmin), (ya + r + (lay.back_z - zmin), lay.back_z + 0.5)]
    fin = bd.extrude(bd.Plane.YZ * bd.Polygon(*prof, align=None), amount=lay.fin)
    xf = lay.T_MB[1, 3]  # x_B of the forearm's centre plane y_M = 0 (x_B = -y_M + this)
    body += fin.moved(bd.Location((xf - lay.fin / 2, 0, 0)))
    for y in (ya, yb):
        body -= _thread_seat(lay, (xf - lay.fin / 2, y, zb), (1, 0, 0), lay.fin)
    solid = _single(body, "phone_mount")
    # print frame: x_p = x_B, y_p = z_B, z_p = y_closed_outer - y_B
    T_pb = transform(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0, 0, k["y_closed"] + w])
    return Part("phone_mount", solid.moved(location(T_pb)), lay.T_MB @ np.linalg.inv(T_pb))


BUILDERS = {"wrist_adapter": wrist_adapter, "wrist_mount": wrist_mount,
            "linking_element": linking_element, "phone_mount": phone_mount}
