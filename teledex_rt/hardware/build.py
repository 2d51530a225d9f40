"""``build(params, out_dir)``: STL + STEP per part, t_ph.toml, params.toml, pictures, GUIDE.md.

``build_release(root)`` regenerates the committed set under ``hardware/stl/`` (shared parts once,
per-preset links and T_PH snippets, the guide of the default preset).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from .assembly import Assembly, assemble
from .guide import write_guide
from .params import DEFAULT_PRESET, PHONES, WRISTS, MountParams
from .parts import PART_NAMES, require_cad
from .tph import t_ph_toml

__all__ = ["BuildResult", "build", "build_release", "STL_TOLERANCE", "RELEASE_PHONES"]

log = logging.getLogger(__name__)

STL_TOLERANCE = 0.05  #: STL linear deflection [mm]
STL_ANGULAR = 0.2  #: STL angular deflection [rad]
#: phone families committed under hardware/stl (iphone-13/14 are the iphone-15 geometry)
RELEASE_PHONES = ("iphone-15", "iphone-15-pro", "iphone-15-pro-max", "iphone-se")


@dataclass
class BuildResult:
    out_dir: Path
    parts: dict[str, Path]  #: part name -> STL
    steps: dict[str, Path]  #: part name -> STEP (empty with step=False)
    t_ph: Path
    params: Path
    guide: Path | None
    pictures: dict[str, Path] = field(default_factory=dict)  #: picture name -> PNG


def _export(asm: Assembly, name: str, out: Path, step: bool, stem: str = "") -> tuple[Path, Path | None]:
    """``<stem>.stl`` (and ``.step``) of part ``name`` in ``out`` (``stem``: default the part's name)."""
    bd = require_cad()
    solid = asm.parts[name].solid
    stl = out / f"{stem or name}.stl"
    if not bd.export_stl(solid, str(stl), tolerance=STL_TOLERANCE, angular_tolerance=STL_ANGULAR):
        raise OSError(f"could not write {stl}")
    stp = None
    if step:
        stp = out / f"{stem or name}.step"
        if not bd.export_step(solid, str(stp), timestamp="2000-01-01T00:00:00"):
            raise OSError(f"could not write {stp}")
    return stl, stp


def _info(asm: Assembly, name: str, stl: Path) -> dict:
    bb = asm.parts[name].solid.bounding_box()
    return {"stl": stl.name, "size": tuple(float(v) for v in bb.size), "volume": float(asm.parts[name].solid.volume)}


def _render_all(asm: Assembly, stls: dict[str, Path], out: Path) -> dict[str, Path]:
    from .render import render_assembly, render_part

    pics = {}
    for name, stl in stls.items():
        bb = asm.parts[name].solid.bounding_box()
        pics[name] = render_part(name, stl, tuple(bb.min), tuple(bb.max), out / f"{name}.png")
    placements = {n: asm.parts[n].placement for n in stls}
    pics["assembly"] = render_assembly(stls, placements, asm.layout, out / "assembly.png")
    pics["assembly_side"] = render_assembly(stls, placements, asm.layout, out / "assembly_side.png",
                                            azimuth=90.0, elevation=-8.0)
    return pics


def build(params: MountParams, out_dir: str | Path, step: bool = True, render: bool = True,
          preset: str | None = None) -> BuildResult:
    """Build every part of ``params`` into ``out_dir``: ``<part>.stl`` (binary, 0.05 mm), ``<part>.step``,
    ``t_ph.toml``, ``params.toml``, the pictures and ``GUIDE.md``."""
    require_cad()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    asm = assemble(params)
    stls, steps = {}, {}
    for name in PART_NAMES:
        stls[name], stp = _export(asm, name, out, step)
        if stp is not None:
            steps[name] = stp
    tph = out / "t_ph.toml"
    tph.write_text(t_ph_toml(params, preset), encoding="utf-8")
    prm = out / "params.toml"
    prm.write_text(params.to_toml(f"teledex-rt wrist mount parameters, preset {preset or 'custom'}"), encoding="utf-8")
    pics = _render_all(asm, stls, out) if render else {}
    guide = write_guide(out / "GUIDE.md", asm.layout, preset, {n: _info(asm, n, stls[n]) for n in PART_NAMES},
                        {k: v.name for k, v in pics.items()})
    log.info("built %s into %s", preset or "custom mount", out)
    return BuildResult(out, stls, steps, tph, prm, guide, pics)


def build_release(root: str | Path = "hardware/stl", render: bool = True) -> dict:
    """Regenerate the committed files (no STEP): ``parts/`` holds each distinct part once,
    ``<preset>/`` the link (which depends on wrist and phone), t_ph.toml and params.toml, and
    ``manifest.json`` maps every preset to its four STL files. The default preset's guide and
    pictures sit at the root."""
    root = Path(root)
    parts_dir = root / "parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    manifest: dict = {"tolerance_mm": STL_TOLERANCE, "presets": {}, "files": {}}

    def record(asm: Assembly, name: str, stl: Path) -> str:
        rel = stl.relative_to(root).as_posix()
        bb = asm.parts[name].solid.bounding_box()
        manifest["files"][rel] = {"part": name, "volume_mm3": round(float(asm.parts[name].solid.volume), 3),
                                  "bbox_mm": [[round(float(v), 4) for v in bb.min], [round(float(v), 4) for v in bb.max]]}
        return rel

    for wrist in WRISTS:
        for phone in RELEASE_PHONES:
            preset = f"{wrist}-{phone}"
            params = MountParams.preset(preset)
            asm = assemble(params)
            d = root / preset
            d.mkdir(exist_ok=True)
            files = {}
            targets = {
                "wrist_adapter": parts_dir / f"wrist_adapter-{wrist}.stl",
                "wrist_mount": parts_dir / "wrist_mount.stl",
                "phone_mount": parts_dir / f"phone_mount-{phone}.stl",
                "linking_element": d / "linking_element.stl",
            }
            for name, target in targets.items():
                rel = target.relative_to(root).as_posix()
                if rel not in manifest["files"]:
                    _export(asm, name, target.parent, step=False, stem=target.stem)  # its own name only
                    record(asm, name, target)
                files[name] = rel
            (d / "t_ph.toml").write_text(t_ph_toml(params, preset), encoding="utf-8")
            (d / "params.toml").write_text(params.to_toml(f"teledex-rt wrist mount parameters, preset {preset}"),
                                           encoding="utf-8")
            manifest["presets"][preset] = {"parts": files, "t_ph": f"{preset}/t_ph.toml"}
    aliases = {a: "iphone-15" for a, ph in PHONES.items() if ph is PHONES["iphone-15"] and a != "iphone-15"}
    manifest["aliases"] = aliases
    (root / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    # the default preset's guide and pictures, referring to the committed files
    params = MountParams.preset(DEFAULT_PRESET)
    asm = assemble(params)
    files = manifest["presets"][DEFAULT_PRESET]["parts"]
    stls = {n: root / files[n] for n in PART_NAMES}
    pics = _render_all(asm, stls, root) if render else {}
    info = {n: dict(_info(asm, n, stls[n]), stl=files[n]) for n in PART_NAMES}
    write_guide(root / "GUIDE.md", asm.layout, DEFAULT_PRESET, info, {k: v.name for k, v in pics.items()},
                t_ph_file=f"{DEFAULT_PRESET}/t_ph.toml", params_file=f"{DEFAULT_PRESET}/params.toml")
    return manifest
