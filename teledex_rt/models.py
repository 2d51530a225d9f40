"""Where robot models come from: the `example-robot-data` package, or any user file.

The package has no Python module: its files sit under
``cmeel.prefix/share/example-robot-data/`` in site-packages, and URDFs refer to
meshes as ``package://example-robot-data/...``, resolved against that ``share``
folder.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import re
import tempfile
import xml.etree.ElementTree as ET

from .errors import ConfigError, TeledexError


class ModelError(TeledexError):
    """A robot model cannot be found or loaded."""


@functools.lru_cache(maxsize=1)
def share_dir() -> str:
    """The ``share`` folder that ``package://`` URIs resolve against.

    Raises:
        ModelError: example-robot-data is not installed (``pip install example-robot-data``).
    """
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    for f in files:
        s = str(f)
        if s.endswith(".urdf") and "/example-robot-data/robots/" in s:
            path = str(f.locate())
            return path.split("/example-robot-data/robots/")[0]
    raise ModelError("the robot models of example-robot-data are not installed: pip install example-robot-data")


def robots_dir() -> str:
    """``<share>/example-robot-data/robots``."""
    return os.path.join(share_dir(), "example-robot-data", "robots")


def resolve_uri(uri: str, base_dir: str | None = None) -> str:
    """A ``package://pkg/rel`` URI, a ``file://`` URI or a path -> an absolute path."""
    if uri.startswith("package://"):
        rest = uri[len("package://"):].lstrip("/")  # "package:///pkg/..." (Talos) is "package://pkg/..."
        return os.path.join(share_dir(), rest)
    if uri.startswith("file://"):
        uri = uri[len("file://"):]
    if not os.path.isabs(uri) and base_dir is not None:
        uri = os.path.join(base_dir, uri)
    return os.path.abspath(uri)


def find_model(source: str, base_dir: str | None = None) -> str:
    """Path of a model given as ``"erd:xarm_description/urdf/xarm7.urdf"`` (example-robot-data),
    ``package://...``, or a path (relative to ``base_dir``).

    Raises:
        ModelError: the file does not exist.
    """
    if source.startswith("erd:"):
        path = os.path.join(robots_dir(), source[4:])
    else:
        path = resolve_uri(source, base_dir)
    if not os.path.isfile(path):
        hint = ""
        if source.startswith("erd:"):
            avail = sorted(d for d in os.listdir(robots_dir()) if d.endswith("_description"))
            hint = f"; example-robot-data has: {', '.join(avail)}"
        raise ModelError(f"robot model {source!r} not found (looked at {path}){hint}")
    return path


_PKG = re.compile(r'filename="package://([^"]+)"')


def urdf_with_absolute_meshes(path: str) -> str:
    """The URDF's text with every ``package://`` mesh path made absolute."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    return _PKG.sub(lambda m: f'filename="{os.path.join(share_dir(), m.group(1).lstrip("/"))}"', text)


def check_model_path(field: str, value: object) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(field, value, 'a path, "package://..." or "erd:<robot>_description/urdf/<file>.urdf"')
    return value


def compose_urdf(arm_path: str, hand_path: str, parent_link: str, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
                 name: str = "arm_hand") -> str:
    """One URDF with the hand's root link fixed to ``parent_link`` of the arm (meshes made absolute).

    Written once to a cache file named after its content; returns its path. Pinocchio and MuJoCo
    then load the same file.

    Raises:
        ConfigError: ``parent_link`` is not a link of the arm, or the two share link/joint names.
    """
    arm = ET.fromstring(urdf_with_absolute_meshes(arm_path))
    hand = ET.fromstring(urdf_with_absolute_meshes(hand_path))
    arm_links = {e.get("name") for e in arm.findall("link")}
    if parent_link not in arm_links:
        raise ConfigError("hand.parent", parent_link, f"a link of {arm_path}: {', '.join(sorted(arm_links))}")
    hand_links = [e.get("name") for e in hand.findall("link")]
    clash = (arm_links & set(hand_links)) | ({e.get("name") for e in arm.findall("joint")}
                                             & {e.get("name") for e in hand.findall("joint")})
    if clash:
        raise ConfigError("hand.source", hand_path, f"a hand whose link and joint names differ from the arm's ({sorted(clash)})")
    children = {e.find("child").get("link") for e in hand.findall("joint")}
    roots = [n for n in hand_links if n not in children]
    out = ET.Element("robot", {"name": name})
    for tree in (arm, hand):
        for e in tree:
            if e.tag in ("link", "joint", "material"):
                out.append(e)
    mount = ET.SubElement(out, "joint", {"name": f"{roots[0]}_mount", "type": "fixed"})
    ET.SubElement(mount, "origin", {"xyz": " ".join(f"{v:.9g}" for v in xyz), "rpy": " ".join(f"{v:.9g}" for v in rpy)})
    ET.SubElement(mount, "parent", {"link": parent_link})
    ET.SubElement(mount, "child", {"link": roots[0]})
    text = ET.tostring(out, encoding="unicode")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = os.path.join(tempfile.gettempdir(), "teledex-rt-models")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{name}-{digest}.urdf")
    if not os.path.isfile(path):
        tmp = path + f".{os.getpid()}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: parallel runs never read a half-written file
    return path


def find_frame(model, name: str, field: str) -> int:
    """Index of the Pinocchio frame called ``name`` (an OP_FRAME, then a BODY, first).

    Raises:
        ConfigError: naming ``field`` and listing the model's link and frame names.
    """
    import pinocchio as pin

    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    if not ids:
        names = sorted({f.name for f in model.frames if f.type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME)})
        raise ConfigError(field, name, f"a link or frame of the model: {', '.join(names)}")
    for kind in (pin.FrameType.OP_FRAME, pin.FrameType.BODY, pin.FrameType.FIXED_JOINT):
        for i in ids:
            if model.frames[i].type == kind:
                return i
    return ids[0]


def load_pinocchio(path: str):
    """A Pinocchio model of a URDF, or of an MJCF (``.xml``/``.mjcf``; its angle units honoured).

    Raises:
        ModelError: Pinocchio cannot read the file (its message included).
    """
    import pinocchio as pin

    try:
        if path.endswith((".xml", ".mjcf")):
            return pin.buildModelFromMJCF(path)
        text = continuous_as_revolute(path)
        return pin.buildModelFromXML(text) if text is not None else pin.buildModelFromUrdf(path)
    except ModelError:
        raise
    except Exception as exc:  # noqa: BLE001 - pinocchio raises plain RuntimeError/ValueError
        raise ModelError(f"Pinocchio cannot load {path}: {exc}") from exc


#: the range given to a continuous joint whose URDF states none [rad]: two turns each way
CONTINUOUS_RANGE = 2 * 3.141592653589793


def continuous_as_revolute(path: str) -> str | None:
    """The URDF's text with every ``continuous`` joint made ``revolute`` (None: it has none).

    Pinocchio models a continuous joint by (cos, sin), two coordinates for one velocity; the IK
    controls angles. The joint keeps its URDF ``<limit lower upper>`` where it states them (the
    Kinova Jaco2 states +-2 pi), else gets +-:data:`CONTINUOUS_RANGE`; ``[limits] lower/upper`` of the
    controller narrow it. Its ``velocity`` and ``effort`` stay as the URDF has them.
    """
    with open(path, encoding="utf-8") as f:
        text = f.read()
    if 'type="continuous"' not in text and "type='continuous'" not in text:
        return None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{path} is not a readable URDF ({exc})") from None
    for j in root.iter("joint"):
        if j.get("type") != "continuous":
            continue
        j.set("type", "revolute")
        lim = j.find("limit")
        if lim is None:
            lim = ET.SubElement(j, "limit", effort="0", velocity="0")
        if lim.get("lower") is None or lim.get("upper") is None or \
                float(lim.get("lower")) >= float(lim.get("upper")):
            lim.set("lower", repr(-CONTINUOUS_RANGE))
            lim.set("upper", repr(CONTINUOUS_RANGE))
    return ET.tostring(root, encoding="unicode")
