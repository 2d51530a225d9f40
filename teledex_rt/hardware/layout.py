"""Where everything goes: the mount's key dimensions and frames, from the parameters alone.

numpy only (no CAD library): :mod:`.parts` builds the solids from these numbers, and
:mod:`.tph` derives T_PH from the same frames, so software reads a mount's offset without
build123d. All lengths [mm], angles [deg] unless named ``*_rad``.

Frames:

* **M** (assembly): origin on the forearm axis at the wrist adapter's mid-plane; x along the
  forearm toward the hand (distal), z up out of the back of the forearm (dorsal), y = z x x.
* **B** (phone body): origin at the phone body's centre, axes as P.
* **P** (phone, ARKit): origin at the rear main camera on the phone's back face; x toward the
  right edge and y toward the top edge (looking at the screen), z out of the screen.
* **H** (hand): origin at the wrist joint centre, ``wrist_offset`` distal of M's origin on the
  forearm axis; axes = M's axes.

Default pose: the front camera sits ``camera_distance`` from the aim point (the palm centre,
``aim_along`` distal of the wrist at ``hand_height``), its axis ``camera_tilt`` below the forearm
axis, so it looks forward and down over the wrist at the back of the hand. The phone is upside
down in portrait: its top edge (front camera, rear camera plateau) is the low end, nearest the
forearm, and the phone rises away from the arm behind the camera; its screen faces the hand.
The pocket's open end is the phone's bottom edge (the port), at the high end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .params import SCREWS, MountParams, Screw

__all__ = ["Layout", "layout", "check", "hand_corners", "fov_angles", "forearm_clearance", "FOREARM_X0"]

FOREARM_X0 = -250.0  #: proximal end of the modelled forearm [mm] (M frame)
SADDLE_HALF_ANGLE = 75.0  #: the adapter's shell spans +-75 deg about the dorsal direction [deg]
HOLE_SPACING = 20.0  #: screw spacing in each link joint [mm]
PAD_PITCH = (24.0, 26.0)  #: adapter pad screw pattern, x and y [mm]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def transform(R: np.ndarray, p) -> np.ndarray:
    """4x4 homogeneous transform from a rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


@dataclass(frozen=True)
class Layout:
    """Derived dimensions [mm] and frames (4x4, M frame unless noted) of one mount."""

    params: MountParams
    screw: Screw
    # forearm and wrist adapter
    r_arm: float  #: forearm radius (circumference / 2 pi)
    r_in: float  #: adapter inner radius (forearm + padding)
    r_out: float  #: adapter shell outer radius
    length: float  #: adapter and wrist mount length along x
    pad_width: float  #: adapter pad / wrist mount plate width along y
    pad_top: float  #: z of the adapter pad's top face (= the wrist mount plate's bottom)
    plate: float  #: wrist mount plate thickness
    pad_holes: tuple  #: (x, y) of the 4 pad screws
    slot_angle: float  #: strap slot centre angle from dorsal [deg]
    # link
    fin: float  #: fin thickness along y (wrist mount and phone mount fins)
    link_t: float  #: link thickness along y
    boss: float  #: boss radius around link holes = link half-width
    link_y0: float  #: link's face against the fins (y); it spans [link_y0, link_y0 + link_t]
    joint_a: tuple  #: the two wrist-mount/link hole centres (x, z) in M
    joint_b_yb: tuple  #: the two phone-mount/link hole centres, y in B
    joint_b_zb: float  #: their z in B
    joint_b: tuple  #: the same (x, z) in M
    bend: tuple  #: link bend point (x, z) in M
    # phone mount (B frame)
    back_z: float  #: z_B of the back plate's outer face
    window: tuple  #: rear camera window x0, y0, x1, y1 in B
    # frames
    T_MB: np.ndarray  #: phone body centre
    T_MP: np.ndarray  #: phone (ARKit) frame
    T_MH: np.ndarray  #: hand frame
    front_camera: np.ndarray  #: front camera position in M
    aim: np.ndarray  #: aim point in M

    @property
    def wrist_mount_top(self) -> float:
        return self.pad_top + self.plate

    def b_to_m(self, p_b) -> np.ndarray:
        """A point in B -> M."""
        p = np.asarray(p_b, float)
        return self.T_MB[:3, :3] @ p + self.T_MB[:3, 3]


def layout(p: MountParams) -> Layout:
    """Every derived dimension and frame of the mount for ``p`` (no checks: see :func:`check`)."""
    s = SCREWS[p.screw]
    w = p.wall
    r_arm = p.wrist_circumference / (2 * math.pi)
    r_in = r_arm + p.padding
    r_out = r_in + w
    length = max(40.0, p.strap_width + p.strap_clearance + 2 * w + 4.0, PAD_PITCH[0] + 2 * s.head_d + 2 * w)
    px, py = PAD_PITCH
    pad_width = py + 2 * max(5.0, s.insert_hole / 2 + 3.0, s.head_d / 2 + 1.5)
    need = s.insert_len + 2.0 if p.fastener == "insert" else s.nut_h + 3.0
    y_hole_in = py / 2 - s.insert_hole / 2
    pad_top = max(r_out + 3.0, math.sqrt(max(r_in**2 - y_hole_in**2, 0.0)) + need)
    plate = max(5.0, s.head_h + 3.5)
    pad_holes = tuple((sx * px / 2, sy * py / 2) for sx in (-1, 1) for sy in (-1, 1))
    slot_angle = SADDLE_HALF_ANGLE - math.degrees((w + p.strap_thickness / 2 + 1.0) / r_in)

    fin = max(w + 2.0, s.insert_len + 2.0 if p.fastener == "insert" else s.nut_h + 3.5)
    link_t = max(8.0, w + s.head_h + 1.5)
    boss = max(7.0, s.head_d / 2 + 0.4 + w)
    link_y0 = fin / 2
    ax1 = -length / 2 + boss + 1.0
    za = pad_top + plate + boss + 1.0
    joint_a = ((ax1 + HOLE_SPACING, za), (ax1, za))  # distal, proximal

    # the phone: front camera C on the view ray, axes from the tilt (upside-down portrait)
    t = math.radians(p.camera_tilt)
    z_p = np.array([math.cos(t), 0.0, -math.sin(t)])  # out of the screen, toward the hand
    y_p = -np.array([math.sin(t), 0.0, math.cos(t)])  # toward the phone's top edge: down and back
    x_p = np.cross(y_p, z_p)  # = -y_M
    R = np.column_stack([x_p, y_p, z_p])
    aim = np.array([p.wrist_offset + p.aim_along, 0.0, p.hand_height])
    C = aim - p.camera_distance * z_p
    T, L, W, c = p.phone_thickness, p.phone_length, p.phone_width, p.phone_clearance
    b_origin = C - R @ np.array([p.front_camera_x, p.front_camera_y, T / 2])
    T_MB = transform(R, b_origin)
    T_MP = T_MB @ transform(np.eye(3), [p.rear_camera_x, p.rear_camera_y, -T / 2])
    T_MH = transform(np.eye(3), [p.wrist_offset, 0.0, 0.0])

    back_z = -T / 2 - w
    m = p.window_margin
    inner_x, inner_y = W / 2 + c - 1.0, L / 2 + c - 1.0
    window = (max(p.bump_x0 - m, -inner_x), max(p.bump_y0 - m, -inner_y),
              min(p.bump_x1 + m, inner_x), min(p.bump_y1 + m, inner_y))
    h_b = boss + 3.0  # hole line behind the back plate; the link clears the plate by 3 mm
    zb = back_z - h_b
    # the fin (with its 45 deg print chamfer toward the closed end) ends 1 mm short of the window
    y3 = window[1] - 1.0 - 2 * boss - h_b
    jb = (y3, y3 - HOLE_SPACING)
    y_bend = L / 2 + c + w + boss + 3.0

    def m_xz(yb: float) -> tuple[float, float]:
        q = T_MB[:3, :3] @ np.array([0.0, yb, zb]) + b_origin
        return float(q[0]), float(q[2])

    return Layout(
        params=p, screw=s, r_arm=r_arm, r_in=r_in, r_out=r_out, length=length, pad_width=pad_width,
        pad_top=pad_top, plate=plate, pad_holes=pad_holes, slot_angle=slot_angle,
        fin=fin, link_t=link_t, boss=boss, link_y0=link_y0, joint_a=joint_a, joint_b_yb=jb, joint_b_zb=zb,
        joint_b=(m_xz(jb[0]), m_xz(jb[1])), bend=m_xz(y_bend), back_z=back_z, window=window,
        T_MB=T_MB, T_MP=T_MP, T_MH=T_MH, front_camera=C, aim=aim,
    )


def hand_corners(p: MountParams) -> np.ndarray:
    """The 4 corners (4 x 3, M frame [mm]) of the hand region that must be in view."""
    x0, x1 = p.wrist_offset, p.wrist_offset + p.hand_length
    hw = p.hand_width / 2
    return np.array([[x, y, p.hand_height] for x in (x0, x1) for y in (-hw, hw)])


def fov_angles(p: MountParams, points: np.ndarray | None = None, lay: Layout | None = None) -> np.ndarray:
    """Angle [deg] of each point (default: the hand corners) off the front camera's axis."""
    lay = lay or layout(p)
    pts = hand_corners(p) if points is None else np.asarray(points, float)
    d = pts - lay.front_camera
    axis = lay.T_MB[:3, 2]
    cosang = (d @ axis) / np.linalg.norm(d, axis=1)
    return np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))


def box_points(T: np.ndarray, size, step: float = 2.0) -> np.ndarray:
    """Points on the surface of a box (centre frame T, full size [mm]) at about ``step`` spacing."""
    size = np.asarray(size, float)
    pts = []
    for ax in range(3):
        a, b = [i for i in range(3) if i != ax]
        ua = np.linspace(-size[a] / 2, size[a] / 2, max(2, int(size[a] / step) + 1))
        ub = np.linspace(-size[b] / 2, size[b] / 2, max(2, int(size[b] / step) + 1))
        A, Bm = np.meshgrid(ua, ub)
        for sgn in (-1, 1):
            q = np.zeros((A.size, 3))
            q[:, a], q[:, b], q[:, ax] = A.ravel(), Bm.ravel(), sgn * size[ax] / 2
            pts.append(q)
    q = np.vstack(pts)
    return q @ T[:3, :3].T + T[:3, 3]


def forearm_clearance(points: np.ndarray, r_arm: float, x1: float) -> float:
    """Smallest distance [mm] from ``points`` (M) to the forearm cylinder (axis x, radius r_arm, x in
    [FOREARM_X0, x1]); negative when a point is inside."""
    q = np.asarray(points, float)
    xc = np.clip(q[:, 0], FOREARM_X0, x1)
    radial = np.hypot(q[:, 1], q[:, 2])
    dx = q[:, 0] - xc
    outside_r = np.maximum(radial - r_arm, 0.0)
    d_out = np.hypot(dx, outside_r)
    inside = (dx == 0) & (radial < r_arm)
    d = np.where(inside, radial - r_arm, d_out)
    # points beyond the end face but within the radius: distance to the end face
    d = np.where((dx != 0) & (radial <= r_arm), np.abs(dx), d)
    return float(d.min())


def phone_size(p: MountParams) -> np.ndarray:
    return np.array([p.phone_width, p.phone_length, p.phone_thickness])


def forearm_end(p: MountParams) -> float:
    """Distal end of the modelled forearm [mm]: the wrist, and at least x = 40 mm."""
    return max(40.0, p.wrist_offset)


def check(p: MountParams) -> None:
    """Geometric checks of a parameter set.

    * the cameras lie on the phone and the aim point on the hand;
    * the whole hand region (``hand_length`` x ``hand_width`` from the wrist, at ``hand_height``)
      is inside the front camera's view: every corner is within ``camera_fov / 2`` of its axis.
      (``fov_angles`` gives each corner's angle off the axis for a parameter set);
    * the phone (as a box) stays >= 5 mm from the forearm (a cylinder of the wrist radius).

    Raises:
        ConfigError: naming the parameter to change.
    """
    hw, hl = p.phone_width / 2, p.phone_length / 2
    for name in ("rear_camera", "front_camera"):
        x, y = getattr(p, name + "_x"), getattr(p, name + "_y")
        if abs(x) > hw or abs(y) > hl:
            raise ConfigError(name + "_x" if abs(x) > hw else name + "_y", x if abs(x) > hw else y,
                              f"a point on the phone: |x| <= {hw:g}, |y| <= {hl:g} mm")
    if p.bump_x0 >= p.bump_x1 or p.bump_y0 >= p.bump_y1:
        raise ConfigError("bump_x1", (p.bump_x0, p.bump_y0, p.bump_x1, p.bump_y1), "x0 < x1 and y0 < y1")
    if p.aim_along > p.hand_length:
        raise ConfigError("aim_along", p.aim_along, f"a point on the hand: <= hand_length = {p.hand_length:g} mm")
    lay = layout(p)
    ang = fov_angles(p, lay=lay)
    if ang.max() > p.camera_fov / 2:
        raise ConfigError(
            "camera_distance", p.camera_distance,
            f"a distance (and camera_tilt) that keeps the whole {p.hand_length:g} x {p.hand_width:g} mm hand in the "
            f"front camera's {p.camera_fov:g} deg view: a hand corner is {ang.max():.1f} deg off-axis "
            f"(> {p.camera_fov / 2:g}); usually a larger camera_distance")
    clear = forearm_clearance(box_points(lay.T_MB, phone_size(p)), lay.r_arm, forearm_end(p))
    if clear < 5.0:
        raise ConfigError("camera_tilt", p.camera_tilt,
                          f"a pose with the phone >= 5 mm from the forearm (it is {clear:.1f} mm): "
                          "a larger camera_tilt or camera_distance lifts it")
    if lay.joint_b_yb[1] - lay.boss < -p.phone_length / 2 - p.phone_clearance:
        raise ConfigError("bump_y0", p.bump_y0, "a camera plateau that leaves room for the link fin below it")
