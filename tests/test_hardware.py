"""The printable wrist mount (teledex_rt.hardware): solids, fits, holes, T_PH, committed files.

Tests that build geometry need build123d (the ``hardware`` extra); tests of the committed files
under hardware/stl need only trimesh and the standard library.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teledex_rt.errors import ConfigError
from teledex_rt.hardware import MountParams, layout, load_t_ph, presets, t_ph
from teledex_rt.hardware.layout import box_points, fov_angles, forearm_clearance, forearm_end, hand_corners, phone_size

ROOT = Path(__file__).resolve().parent.parent
STL_DIR = ROOT / "hardware" / "stl"
PLATE = (220.0, 220.0, 250.0)
SMALL, LARGE, DEFAULT = "S-iphone-se", "L-iphone-15-pro-max", "M-iphone-15"


# ---- parameters (no CAD library) ----------------------------------------------------------------

def test_presets_and_defaults():
    names = presets()
    assert DEFAULT in names and SMALL in names and LARGE in names and len(names) == 18
    p = MountParams.preset(DEFAULT)
    assert p == MountParams()  # the dataclass defaults are the default preset
    assert MountParams.preset("L-iphone-15-pro-max").phone_length == 159.9
    assert math.isclose(layout(MountParams.preset("S-iphone-15")).r_arm, 150 / (2 * math.pi))


@pytest.mark.parametrize("field,value", [
    ("wall", 1.0), ("wall", 9.0), ("wrist_circumference", 250.0), ("phone_clearance", -0.1),
    ("screw", "M5"), ("fastener", "glue"), ("camera_tilt", float("nan")),
])
def test_bad_parameter_names_the_field(field, value):
    with pytest.raises(ConfigError) as e:
        MountParams(**{field: value})
    assert e.value.field == field and field in str(e.value)


def test_validate_raises_when_the_hand_is_out_of_view():
    with pytest.raises(ConfigError) as e:
        MountParams(camera_distance=90.0)
    assert e.value.field == "camera_distance" and "off-axis" in str(e.value)
    with pytest.raises(ConfigError):
        MountParams(camera_fov=50.0)
    p = MountParams()
    assert fov_angles(p).max() < p.camera_fov / 2 - 2.0  # the default keeps a margin
    with pytest.raises(ConfigError) as e:
        MountParams.preset("XL-iphone-15")
    assert e.value.field == "preset"


def test_params_and_t_ph_import_without_build123d():
    code = ("import sys; sys.modules['build123d'] = None\n"
            "from teledex_rt.hardware import MountParams, t_ph\n"
            "from teledex_rt.hardware.parts import require_cad\n"
            "print(t_ph(MountParams())[2, 3])\n"
            "try:\n    require_cad()\nexcept Exception as e:\n    print(type(e).__mro__[1].__name__, e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert float(out.stdout.splitlines()[0]) > 0.05  # the hand is in front of the screen
    assert 'pip install "teledex-rt[hardware]"' in out.stdout and "TeledexError" in out.stdout


def test_t_ph_loads_into_a_controller(tmp_path):
    from teledex_rt.config import ControllerConfig
    from teledex_rt.hardware.tph import t_ph_toml

    p = MountParams.preset(DEFAULT)
    snippet = tmp_path / "t_ph.toml"
    snippet.write_text(t_ph_toml(p, DEFAULT))
    keys = [ln for ln in snippet.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(keys) == 2 and not any("[" + "mapping]" in k for k in keys)
    text = (ROOT / "controllers" / "xarm7.toml").read_text()
    text = text.replace("[mapping]\n", "[mapping]\n" + "\n".join(keys) + "\n", 1)
    ctl = tmp_path / "xarm7_wrist.toml"
    ctl.write_text(text)
    cfg = ControllerConfig.load(ctl)
    T = t_ph(p)
    assert np.allclose(cfg.mapping.hand_offset, T[:3, 3], atol=1e-6)
    assert np.allclose(cfg.mapping.hand_rotation, T[:3, :3], atol=1e-7)
    assert np.allclose(load_t_ph(snippet), T, atol=1e-6)


def test_pose_clears_the_forearm_and_is_compact():
    for name in (SMALL, DEFAULT, LARGE):
        p = MountParams.preset(name)
        lay = layout(p)
        assert forearm_clearance(box_points(lay.T_MB, phone_size(p)), lay.r_arm, forearm_end(p)) >= 5.0
        centre = lay.T_MB[:3, 3]
        assert np.linalg.norm(centre - lay.T_MH[:3, 3]) < 170.0  # phone centre near the wrist
        assert fov_angles(p).max() <= p.camera_fov / 2


# ---- built geometry (build123d) -----------------------------------------------------------------

@pytest.fixture(scope="module")
def built(tmp_path_factory):
    pytest.importorskip("build123d")
    from teledex_rt.hardware.assembly import assemble
    from teledex_rt.hardware.build import build

    out = {}
    for name in (SMALL, LARGE):
        out[name] = assemble(MountParams.preset(name))
    out["nut"] = assemble(MountParams.preset(DEFAULT, fastener="nut", screw="M4"))
    d = tmp_path_factory.mktemp("build")
    res = build(MountParams.preset(DEFAULT), d, step=True, render=True, preset=DEFAULT)
    out[DEFAULT] = assemble(MountParams.preset(DEFAULT))
    out["result"] = res
    return out


def _mesh(solid, tmp_path, name):
    trimesh = pytest.importorskip("trimesh")
    import build123d as bd

    f = tmp_path / f"{name}.stl"
    assert bd.export_stl(solid, str(f), tolerance=0.05, angular_tolerance=0.2)
    return trimesh.load(f, force="mesh")


@pytest.mark.parametrize("which", [SMALL, LARGE, "nut"])
def test_parts_are_closed_manifold_and_fit_the_plate(built, which, tmp_path):
    asm = built[which]
    for name, part in asm.parts.items():
        s = part.solid
        assert s.is_valid and len(s.solids()) == 1 and s.volume > 1000.0, name
        m = _mesh(s, tmp_path, name)
        assert m.is_watertight and m.is_volume and m.volume > 0, name
        assert abs(m.volume - s.volume) / s.volume < 0.01, name
        lo, hi = m.bounds
        assert lo[2] > -1e-3 and abs(lo[2]) < 1e-3, f"{name} is not on the plate"
        assert np.all(hi - lo <= np.array(PLATE)), f"{name} {hi - lo} exceeds the build volume"


def _planes(solid):
    import build123d as bd

    out = []
    for f in solid.faces():
        if f.geom_type == bd.GeomType.PLANE:
            c = f.center()
            n = f.normal_at(c)
            out.append((np.array(tuple(n)), np.array(tuple(c)), f.area))
    return out


def _plane(solid, n_exp, p_exp, tol=3.0):
    """The planar face of ``solid`` whose outward normal is n_exp and plane passes near p_exp:
    returns its measured (normal, offset n.x). Selection is loose; the value is the face's own."""
    n_exp, p_exp = np.asarray(n_exp, float), np.asarray(p_exp, float)
    best = None
    for n, c, area in _planes(solid):
        if n @ n_exp > 0.9995 and abs((c - p_exp) @ n) < tol:
            d = abs((c - p_exp) @ n)
            if best is None or d < best[0] - 1e-9 or (abs(d - best[0]) < 1e-9 and area > best[2]):
                best = (d, (n, float(n @ c)), area)
    assert best is not None, f"no face with normal {n_exp} near {p_exp}"
    return best[1]


def _cylinders(solid, radius=None):
    import build123d as bd

    out = []
    for f in solid.faces():
        if f.geom_type == bd.GeomType.CYLINDER and (radius is None or abs(f.radius - radius) < 1e-3):
            ax = f.axis_of_rotation
            out.append((np.array(tuple(ax.position)), np.array(tuple(ax.direction)), f.radius))
    return out


def _pocket_in_b(asm):
    """The phone mount in the phone body frame B, and its measured pocket planes."""
    from teledex_rt.hardware.parts import location

    lay, p = asm.layout, asm.params
    part = asm.parts["phone_mount"]
    solid = part.solid.moved(location(np.linalg.inv(lay.T_MB) @ part.placement))
    W, L, T = p.phone_width, p.phone_length, p.phone_thickness
    ex = dict(x0=(+1, 0, 0, -W / 2), x1=(-1, 0, 0, W / 2), closed=(0, -1, 0, L / 2), open_=(0, -1, 0, -L / 2),
              floor=(0, 0, 1, -T / 2), lip=(0, 0, -1, T / 2))
    got = {}
    for k, (nx, ny, nz, off) in ex.items():
        n = np.array([nx, ny, nz], float)
        probe = np.zeros(3)
        probe[np.argmax(np.abs(n))] = off
        if k == "open_":  # the open end: the side walls' end faces
            probe[0] = W / 2 + p.phone_clearance + p.wall / 2
        if k == "lip":
            probe[0] = W / 2
        if k == "floor":
            probe[1] = -L / 4  # away from the camera window
        got[k] = _plane(solid, n, probe)
    return solid, got


@pytest.mark.parametrize("which", [SMALL, LARGE])
def test_pocket_is_the_phone_plus_clearance(built, which):
    import build123d as bd

    asm = built[which]
    p = asm.params
    c = p.phone_clearance
    solid, g = _pocket_in_b(asm)
    width = -g["x0"][1] - g["x1"][1]  # outward normals +x / -x
    length = -g["closed"][1] + g["open_"][1]
    depth = -g["lip"][1] - g["floor"][1]
    assert width == pytest.approx(p.phone_width + 2 * c, abs=0.01)
    assert length == pytest.approx(p.phone_length + 2 * c, abs=0.01)
    assert depth == pytest.approx(p.phone_thickness + c, abs=0.01)
    # and by rays through the real solid: across the pocket, and floor -> lip under the lip
    hits = solid.find_intersection_points(bd.Axis((0, -p.phone_length / 4, 0), (1, 0, 0)))
    xs = sorted(h[0].X for h in hits)
    inner = [x for x in xs if abs(x) < p.phone_width / 2 + c + 0.01]
    assert max(inner) - min(inner) == pytest.approx(p.phone_width + 2 * c, abs=0.01)
    x_lip = p.phone_width / 2 - p.lip_overlap / 2
    zs = sorted(h[0].Z for h in solid.find_intersection_points(bd.Axis((x_lip, 0, 0), (0, 0, 1))))
    assert min(z for z in zs if z > 0) - max(z for z in zs if z < 0) == pytest.approx(p.phone_thickness + c, abs=0.01)


def _line_distance(p1, d1, p2, d2):
    d1 = d1 / np.linalg.norm(d1)
    return float(np.linalg.norm(np.cross(p2 - p1, d1))), float(abs(abs(d1 @ (d2 / np.linalg.norm(d2))) - 1))


def _unique_axes(cyls):
    """One entry per hole axis (a hole may be several cylindrical faces)."""
    out = {}
    for p, d, r in cyls:
        foot = p - (p @ d) * d  # the axis' point nearest the origin
        out.setdefault(tuple(np.round(foot, 3)), (p, d, r))
    return list(out.values())


@pytest.mark.parametrize("which", [SMALL, LARGE, "nut"])
def test_screw_holes_line_up(built, which):
    asm = built[which]
    s = asm.layout.screw
    r_clear = s.clearance / 2
    placed = {n: asm.placed(n) for n in asm.parts}
    seat_r = s.insert_hole / 2 if asm.params.fastener == "insert" else r_clear

    def matched(holes, other, radius):
        cands = _cylinders(placed[other], radius)
        n = 0
        for p1, d1, _ in holes:
            best = min((_line_distance(p1, d1, p2, d2) for p2, d2, _ in cands), default=(1e9, 1e9))
            assert best[0] < 0.05 and best[1] < 1e-6, f"hole at {p1} has no partner in {other}: {best}"
            n += 1
        return n

    link = _unique_axes(_cylinders(placed["linking_element"], r_clear))
    assert len(link) == 4
    # each link hole matches a seat in the wrist mount fin or the phone mount fin
    wm = _cylinders(placed["wrist_mount"], seat_r)
    pm = _cylinders(placed["phone_mount"], seat_r)
    to_wm = [h for h in link if any(_line_distance(h[0], h[1], q[0], q[1])[0] < 0.05 for q in wm)]
    to_pm = [h for h in link if any(_line_distance(h[0], h[1], q[0], q[1])[0] < 0.05 for q in pm)]
    assert len(to_wm) == 2 and len(to_pm) == 2, "two screws per link joint"
    matched(to_wm, "wrist_mount", seat_r)
    matched(to_pm, "phone_mount", seat_r)
    # wrist mount plate -> adapter pad: 4 vertical holes
    plate = [h for h in _cylinders(placed["wrist_mount"], r_clear) if abs(h[1][2]) > 0.999]
    assert len({tuple(np.round(h[0][:2], 3)) for h in plate}) == 4
    assert matched(plate, "wrist_adapter", seat_r) == len(plate)


def _measured_t_ph(asm):
    """T_PH from the placed solids: pocket faces -> phone pose -> rear camera; adapter bore -> hand."""
    p, lay = asm.params, asm.layout
    pm = asm.placed("phone_mount")
    R, o = lay.T_MB[:3, :3], lay.T_MB[:3, 3]  # used only to pick faces
    W, L, T = p.phone_width, p.phone_length, p.phone_thickness

    def face(nb, pb):
        n, off = _plane(pm, R @ np.asarray(nb, float), o + R @ np.asarray(pb, float))
        return n, off

    nx0, ox0 = face((1, 0, 0), (-W / 2, 0, 0))
    nx1, ox1 = face((-1, 0, 0), (W / 2, 0, 0))
    nyc, oyc = face((0, -1, 0), (0, L / 2, 0))
    nyo, oyo = face((0, -1, 0), (W / 2 + p.phone_clearance + p.wall / 2, -L / 2, 0))
    nzf, ozf = face((0, 0, 1), (0, -L / 4, -T / 2))
    z = nzf
    x = nx0 - nx1
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    # centre: mid-planes of the side walls and of closed end / open end, T/2 above the floor
    mid_x = ox0 + (-ox0 - ox1) / 2  # along the +x normal: x0 = ox0, x1 = -ox1
    mid_y = oyc + (-oyc + oyo) / 2  # along the -y normals of both end faces
    b = np.array([mid_x, mid_y, ozf + T / 2])
    centre = np.linalg.solve(np.array([nx0, nyc, nzf]), b)
    T_MB = np.eye(4)
    T_MB[:3, :3] = np.column_stack([x, y, z])
    T_MB[:3, 3] = centre
    T_MP = T_MB.copy()
    T_MP[:3, 3] = centre + T_MB[:3, :3] @ np.array([p.rear_camera_x, p.rear_camera_y, -T / 2])
    # the hand: adapter bore axis, mid-plane of its end faces, dorsal = toward the pad
    ad = asm.placed("wrist_adapter")
    (pa, da, _), = [c for c in _cylinders(ad, lay.r_in)][:1]
    da = da if da[0] > 0 else -da
    ends = [(n, c) for n, c, _ in _planes(ad) if abs(n @ da) > 0.9999]
    offs = sorted({round(float(da @ c), 6) for n, c in ends})
    mid = (offs[0] + offs[-1]) / 2
    origin = pa + (mid - da @ pa) * da
    top_n, top_off = _plane(ad, [0, 0, 1], [0, 0, lay.pad_top])
    zt = top_n - (top_n @ da) * da
    zt /= np.linalg.norm(zt)
    T_MH = np.eye(4)
    T_MH[:3, :3] = np.column_stack([da, np.cross(zt, da), zt])
    T_MH[:3, 3] = origin + p.wrist_offset * da
    T_PH = np.linalg.inv(T_MP) @ T_MH
    T_PH[:3, 3] *= 1e-3
    return T_PH


def test_exported_t_ph_matches_the_assembled_geometry(built):
    res = built["result"]
    exported = load_t_ph(res.t_ph)
    for which in (DEFAULT, SMALL, LARGE):
        asm = built[which]
        meas = _measured_t_ph(asm)
        ref = exported if which == DEFAULT else t_ph(asm.params)
        assert np.abs(meas[:3, 3] - ref[:3, 3]).max() < 0.2e-3, which
        dR = meas[:3, :3].T @ ref[:3, :3]
        ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(dR) - 1) / 2))))
        assert ang < 0.1, which


def test_parts_do_not_interfere_and_clear_the_forearm(built, tmp_path):
    for which in (SMALL, LARGE):
        asm = built[which]
        bad = {k: v for k, v in asm.interference().items() if v > 0.5}
        assert not bad, bad
        lay = asm.layout
        for name in asm.parts:
            m = _mesh(asm.placed(name), tmp_path, f"{which}-{name}")
            assert forearm_clearance(m.vertices, lay.r_arm, forearm_end(asm.params)) > 1.0, name


def _hits(asm, origin, target):
    import build123d as bd

    d = np.asarray(target, float) - origin
    dist = float(np.linalg.norm(d))
    ax = bd.Axis(tuple(origin), tuple(d / dist))
    for n in asm.parts:
        for pt, _ in asm.placed(n).find_intersection_points(ax):
            t = (np.array(tuple(pt)) - origin) @ d / dist
            if 0.5 < t < dist:
                return n
    return None


@pytest.mark.parametrize("which", [SMALL, LARGE])
def test_cameras_see_past_the_mount(built, which):
    asm = built[which]
    p, lay = asm.params, asm.layout
    # front camera -> a grid over the hand region: nothing of the mount in the way
    c = hand_corners(p)
    for u in np.linspace(0, 1, 5):
        for v in np.linspace(0, 1, 3):
            q = c[0] + u * (c[2] - c[0]) + v * (c[1] - c[0])
            assert _hits(asm, lay.front_camera, q) is None, f"view of the hand point {q} blocked"
    # rear main camera: a 35 deg cone out of the back is clear (ARKit tracks with it)
    o = lay.T_MP[:3, 3] + 0.0
    R = lay.T_MP[:3, :3]
    for a in np.radians([0, 35]):
        for b in np.radians(np.arange(0, 360, 45)):
            d = R @ np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), -math.cos(a)])
            assert _hits(asm, o - R[:, 2] * 0.0, o + 300 * d) is None, f"rear camera ray {d} blocked"


def test_build_writes_parts_guide_pictures_and_t_ph(built):
    res = built["result"]
    for f in list(res.parts.values()) + list(res.steps.values()) + [res.t_ph, res.params, res.guide]:
        assert f.is_file() and f.stat().st_size > 0, f
    assert set(res.steps) == set(res.parts) == {"wrist_adapter", "wrist_mount", "linking_element", "phone_mount"}
    guide = res.guide.read_text()
    from PIL import Image

    for name, png in res.pictures.items():
        assert f"]({png.name})" in guide, name
        img = np.asarray(Image.open(png).convert("RGB"), float)
        assert img.shape == (600, 800, 3)
        assert img.std(axis=(0, 1)).max() > 10  # not a blank frame
    assert {"assembly", "phone_mount", "wrist_adapter"} <= set(res.pictures)
    for word in ("Print settings", "Bill of materials", "hand_offset", "PETG", "hook-and-loop", "Supports: none"):
        assert word in guide
    loaded = MountParams(**__import__("tomllib").loads(res.params.read_text()))
    assert loaded == MountParams.preset(DEFAULT)


def test_cli_builds_and_rejects_bad_parameters(tmp_path):
    pytest.importorskip("build123d")
    import argparse

    from teledex_rt.hardware.cli import add_cli

    parser = argparse.ArgumentParser()
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["hardware", "build", "--wrist", "S", "--phone", "iphone-se", "--param",
                              "camera_distance=160", "--out", str(tmp_path / "o"), "--no-step", "--no-render"])
    assert args.func(args) == 0
    assert (tmp_path / "o" / "phone_mount.stl").is_file() and not (tmp_path / "o" / "phone_mount.step").exists()
    assert "camera_distance = 160.0" in (tmp_path / "o" / "params.toml").read_text()
    for bad in (["--param", "wall=1"], ["--param", "nonsense=3"], ["--preset", "M-nokia"]):
        args = parser.parse_args(["hardware", "build", "--out", str(tmp_path / "x"), "--no-render"] + bad)
        with pytest.raises(ConfigError):
            args.func(args)


# ---- the committed files (trimesh + stdlib) -----------------------------------------------------

def _manifest():
    f = STL_DIR / "manifest.json"
    if not f.is_file():
        pytest.fail("hardware/stl/manifest.json is missing: run "
                    "teledex-rt hardware build --release --replace --out hardware/stl")
    return json.loads(f.read_text())


def test_committed_stl_files_are_printable():
    trimesh = pytest.importorskip("trimesh")
    man = _manifest()
    assert len(man["presets"]) >= 12
    for rel, info in man["files"].items():
        m = trimesh.load(STL_DIR / rel, force="mesh")
        assert m.is_watertight and m.is_volume, rel
        assert m.volume == pytest.approx(info["volume_mm3"], rel=0.01), rel
        lo, hi = m.bounds
        assert abs(lo[2]) < 1e-3 and np.all(hi - lo <= np.array(PLATE)), rel
    for preset, entry in man["presets"].items():
        assert all((STL_DIR / f).is_file() for f in entry["parts"].values()), preset


def test_committed_t_ph_equals_the_computed_one():
    man = _manifest()
    for preset, entry in man["presets"].items():
        assert np.allclose(load_t_ph(STL_DIR / entry["t_ph"]), t_ph(MountParams.preset(preset)), atol=2e-6), preset
    guide = (STL_DIR / "GUIDE.md").read_text()
    for png in ("assembly.png", "phone_mount.png", "wrist_adapter.png", "linking_element.png", "wrist_mount.png"):
        assert f"]({png})" in guide and (STL_DIR / png).is_file()


def test_committed_stl_files_are_what_the_code_builds(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("build123d")
    from teledex_rt.hardware.assembly import assemble

    man = _manifest()
    for preset in (DEFAULT, SMALL):
        asm = assemble(MountParams.preset(preset))
        for name, rel in man["presets"][preset]["parts"].items():
            committed = trimesh.load(STL_DIR / rel, force="mesh")
            solid = asm.parts[name].solid
            assert committed.volume == pytest.approx(solid.volume, rel=0.005), rel
            bb = solid.bounding_box()
            assert np.allclose(committed.bounds, [tuple(bb.min), tuple(bb.max)], atol=0.1), rel
