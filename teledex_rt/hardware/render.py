"""Pictures of the generated STL files, rendered offscreen with MuJoCo (EGL when headless) through
:mod:`teledex_rt.robot.render`.

Each scene is a small MJCF model: the STL meshes (scale 0.001: mm -> m, contype/conaffinity 0),
a floor, lights and an off-axis free camera; PNGs are written with Pillow (a quantised palette
keeps them small).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np

from .layout import Layout, forearm_end, FOREARM_X0, hand_corners, phone_size

__all__ = ["render_part", "render_assembly", "SIZE"]

log = logging.getLogger(__name__)

SIZE = (800, 600)  #: picture width, height [px]
COLORS = {
    "wrist_adapter": "0.20 0.45 0.80 1",
    "wrist_mount": "0.95 0.55 0.15 1",
    "linking_element": "0.25 0.70 0.35 1",
    "phone_mount": "0.85 0.25 0.30 1",
}


def _quat(R: np.ndarray) -> str:
    """MuJoCo quaternion (w x y z) of a rotation matrix."""
    R = np.asarray(R, float)
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = math.copysign(x, R[2, 1] - R[1, 2])
    y = math.copysign(y, R[0, 2] - R[2, 0])
    z = math.copysign(z, R[1, 0] - R[0, 1])
    return f"{w:.8f} {x:.8f} {y:.8f} {z:.8f}"


def _v(p, scale=1e-3) -> str:
    return " ".join(f"{float(c) * scale:.6f}" for c in p)


def _scene(assets: str, body: str, floor_z: float) -> str:
    w, h = SIZE
    return f"""<mujoco model="mount">
  <visual><global offwidth="{w}" offheight="{h}"/><quality shadowsize="4096"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/></visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.97 0.98 1" rgb2="0.80 0.84 0.90" width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.93 0.93 0.93" rgb2="0.84 0.84 0.84" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0"/>
    {assets}
  </asset>
  <worldbody>
    <light pos="0.3 -0.4 0.9" dir="-0.3 0.4 -0.9" diffuse="0.55 0.55 0.55" castshadow="true"/>
    <light pos="-0.5 0.3 0.6" dir="0.5 -0.3 -0.6" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom type="plane" size="1 1 0.01" pos="0 0 {floor_z:.6f}" material="grid" contype="0" conaffinity="0"/>
    {body}
  </worldbody>
</mujoco>"""


def _render(xml: str, lookat, distance: float, azimuth: float, elevation: float, png: Path) -> Path:
    """A SIZE picture of the MJCF ``xml`` from a free camera looking at ``lookat`` [m] from ``distance`` [m],
    ``azimuth`` and ``elevation`` [deg], written as a palette PNG to ``png``."""
    from PIL import Image

    from ..robot.render import FreeCamera, MjcfScene, headless_gl

    headless_gl()
    w, h = SIZE
    rgb = MjcfScene(xml).render(FreeCamera(lookat, distance, azimuth, elevation), width=w, height=h)
    png = Path(png)
    Image.fromarray(rgb).quantize(colors=96, method=Image.Quantize.MEDIANCUT).save(png, optimize=True)
    log.info("rendered %s", png)
    return png


def _mesh_asset(name: str, stl: Path) -> str:
    return f'<mesh name="{name}" file="{Path(stl).resolve()}" scale="0.001 0.001 0.001"/>'


def render_part(name: str, stl: str | os.PathLike, bbox_min, bbox_max, png: str | os.PathLike) -> Path:
    """One part as printed (print frame, on the floor), from above at an angle."""
    lo, hi = np.asarray(bbox_min, float) * 1e-3, np.asarray(bbox_max, float) * 1e-3
    c = (lo + hi) / 2
    ext = float(np.linalg.norm(hi - lo))
    rgba = COLORS.get(name, "0.7 0.7 0.7 1")
    body = f'<geom type="mesh" mesh="{name}" rgba="{rgba}" contype="0" conaffinity="0"/>'
    xml = _scene(_mesh_asset(name, stl), body, 0.0)
    return _render(xml, c, 1.25 * ext + 0.03, 135.0, -30.0, png)


def render_assembly(stls: dict[str, str], placements: dict[str, np.ndarray], lay: Layout,
                    png: str | os.PathLike, azimuth: float = 120.0, elevation: float = -18.0) -> Path:
    """The parts placed in M, the phone as a translucent box, the forearm as a translucent
    cylinder, the in-view hand region as a translucent slab, the aim point and the view ray."""
    p = lay.params
    assets, body = [], []
    for name, stl in stls.items():
        assets.append(_mesh_asset(name, stl))
        T = placements[name]
        body.append(f'<geom type="mesh" mesh="{name}" pos="{_v(T[:3, 3])}" quat="{_quat(T[:3, :3])}" '
                    f'rgba="{COLORS.get(name, "0.7 0.7 0.7 1")}" contype="0" conaffinity="0"/>')
    size = phone_size(p) / 2
    body.append(f'<geom type="box" size="{_v(size)}" pos="{_v(lay.T_MB[:3, 3])}" quat="{_quat(lay.T_MB[:3, :3])}" '
                'rgba="0.15 0.15 0.2 0.35" contype="0" conaffinity="0"/>')
    x1 = forearm_end(p)
    body.append(f'<geom type="cylinder" fromto="{_v([FOREARM_X0 * 0.55, 0, 0])} {_v([x1, 0, 0])}" '
                f'size="{lay.r_arm * 1e-3:.6f}" rgba="0.95 0.80 0.70 0.35" contype="0" conaffinity="0"/>')
    hc = hand_corners(p)
    centre = hc.mean(axis=0) - [0, 0, 6.0]
    half = [p.hand_length / 2, p.hand_width / 2, 6.0]
    body.append(f'<geom type="box" size="{_v(half)}" pos="{_v(centre)}" rgba="0.95 0.80 0.70 0.30" '
                'contype="0" conaffinity="0"/>')
    body.append(f'<geom type="sphere" size="0.004" pos="{_v(lay.aim)}" rgba="0.9 0.1 0.1 1" contype="0" conaffinity="0"/>')
    body.append(f'<geom type="capsule" fromto="{_v(lay.front_camera)} {_v(lay.aim)}" size="0.0008" '
                'rgba="0.9 0.1 0.1 0.8" contype="0" conaffinity="0"/>')
    for q in hc:
        body.append(f'<geom type="capsule" fromto="{_v(lay.front_camera)} {_v(q)}" size="0.0004" '
                    'rgba="0.9 0.5 0.1 0.5" contype="0" conaffinity="0"/>')
    floor = -(lay.r_arm + 45.0) * 1e-3
    xml = _scene("\n    ".join(assets), "\n    ".join(body), floor)
    lookat = np.array([(p.wrist_offset + p.hand_length) / 2 - 30.0, 0.0, 70.0]) * 1e-3
    return _render(xml, lookat, 0.48, azimuth, elevation, png)
