"""Each room imports only what it uses: the stages load no network, no MuJoCo, no HDF5; the CLI's parser
loads none of the heavy libraries (``teledex-rt --help`` answers at once). Fresh interpreters."""

import json
import subprocess
import sys

import pytest

HEAVY_FOR_STAGES = ("websockets", "teledex_rt.link.server", "mujoco", "h5py")
HEAVY_FOR_HELP = ("scipy", "filterpy", "mujoco", "h5py", "pinocchio", "websockets", "numba", "proxsuite")


def _loaded(code: str, names) -> list:
    out = subprocess.run([sys.executable, "-c", code + f"\nimport sys, json\nprint(json.dumps([m for m in {list(names)!r} "
                          "if m in sys.modules]))"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("module", ["teledex_rt", "teledex_rt.ik", "teledex_rt.filter", "teledex_rt.trajectory",
                                    "teledex_rt.mapping", "teledex_rt.hand", "teledex_rt.hand.retarget",
                                    "teledex_rt.pipeline", "teledex_rt.types", "teledex_rt.link.wire",
                                    "teledex_rt.link.trace"])
def test_a_stage_loads_no_network_no_mujoco_no_hdf5(module):
    assert _loaded(f"import {module}", HEAVY_FOR_STAGES) == []


@pytest.mark.parametrize("module", ["teledex_rt.pipeline", "teledex_rt.ik", "teledex_rt.filter", "teledex_rt.trajectory",
                                    "teledex_rt.mapping", "teledex_rt.hand", "teledex_rt.types"])
def test_the_stages_and_the_pipeline_do_not_import_the_link(module):
    """Sample and LinkEvent are neutral types (teledex_rt.types): the pipeline takes them without the link."""
    assert _loaded(f"import {module}", ("teledex_rt.link", "teledex_rt.link.wire", "teledex_rt.link.trace")) == []


def test_the_cli_parser_loads_no_heavy_library():
    assert _loaded("import teledex_rt.cli as c\nc.build_parser().format_help()", HEAVY_FOR_HELP) == []


def test_the_lazy_names_still_work():
    import teledex_rt
    import teledex_rt.hand
    import teledex_rt.link

    assert teledex_rt.Session.__name__ == "Session" and teledex_rt.read_trace.__name__ == "read_trace"
    assert teledex_rt.hand.Retargeter.__name__ == "Retargeter"
    assert teledex_rt.link.LinkServer.__name__ == "LinkServer"
    with pytest.raises(AttributeError):
        teledex_rt.no_such_thing  # noqa: B018


def test_only_the_robot_and_the_handlers_import_mujoco():
    """MuJoCo in one room: simulation and rendering (``teledex_rt/robot/``) and the ``teledex``-compatible
    handlers (``teledex_rt/handlers/``); everything else renders or checks through ``teledex_rt.robot``."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "teledex_rt"
    allowed = (root / "robot", root / "handlers")
    offenders = []
    for path in sorted(root.rglob("*.py")):
        if any(path.is_relative_to(a) for a in allowed):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            if any(n == "mujoco" or n.startswith("mujoco.") for n in names):
                offenders.append(f"{path.relative_to(root.parent)}:{node.lineno}")
    assert offenders == [], "import mujoco outside teledex_rt/robot/ and teledex_rt/handlers/: " + ", ".join(offenders)


def test_the_recorder_reads_a_robot_only_through_its_interface():
    """record/ never touches a robot's MuJoCo model or data (``robot.model``, ``robot.data``): its states come
    from ``Robot.sim_state`` and its cameras from the robot room (``robot/cameras.py``)."""
    import ast
    import pathlib

    import teledex_rt

    found = []
    for f in sorted((pathlib.Path(teledex_rt.__file__).parent / "record").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Attribute) and node.attr in ("model", "data")
                    and isinstance(node.value, ast.Name) and node.value.id == "robot"):
                found.append(f"{f.name}:{node.lineno} robot.{node.attr}")
    assert found == []
