"""`pip install teledex-rt` (a wheel, no checkout) runs the embedded demo and finds every resource."""

import os
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = out.glob("teledex_rt-*.whl")
    return whl


def test_the_wheel_carries_every_subpackage_and_resource(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for init in (ROOT / "teledex_rt").rglob("__init__.py"):
        assert init.relative_to(ROOT).as_posix() in names, f"{init} missing: add it to pyproject's packages"
    for folder, pattern in (("controllers", "*.toml"), ("controllers/hands", "*.toml"), ("filters", "*.toml"),
                            ("benchmarks", "bench_*.py")):
        files = sorted((ROOT / folder).glob(pattern))
        assert files
        for f in files:
            assert f"teledex_rt/{folder}/{f.name}" in names
    for data in ("demo_trace.jsonl", "human_hand_world_landmarks.npy", "human_joint_right.npy"):
        assert f"teledex_rt/data/{data}" in names  # the demo's trace, the hand bench's and tests' recordings


def venv_seeing_these_dependencies(venv: Path) -> Path:
    """A fresh venv whose own site-packages comes first and that also sees this interpreter's installed
    dependencies (so the test needs no network). ``--system-site-packages`` would not do: run from inside
    a venv it exposes the *base* interpreter's packages, not this venv's. Returns its python."""
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    inner = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                           check=True, capture_output=True, text=True, timeout=60).stdout.strip()
    outer = [p for p in (*site.getsitepackages(), site.getusersitepackages()) if os.path.isdir(p)]
    # addsitedir (not a bare path line) so the outer folders' own .pth files (cmeel's for Pinocchio) run
    Path(inner, "zz_outer_site.pth").write_text("".join(f"import site; site.addsitedir({p!r})\n" for p in outer))
    return py


def test_an_installed_wheel_runs_the_demo_outside_the_checkout(wheel, tmp_path):
    venv = tmp_path / "venv"
    py = venv_seeing_these_dependencies(venv)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, timeout=300,
                   capture_output=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL") or "egl"}
    env.pop("PYTHONPATH", None)
    where = subprocess.run(
        [str(py), "-c", "import teledex_rt.config as c, teledex_rt.filter as f; print(c.CONTROLLERS_DIR); "
                        "print(f.FILTERS_DIR); print(c.ControllerConfig.load('panda').model.ee_frame)"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr[-2000:]
    controllers, filters, _ = where.stdout.split("\n", 2)
    assert Path(controllers).is_relative_to(venv) and Path(filters).is_relative_to(venv)  # not the checkout's
    demo = subprocess.run([str(venv / "bin" / "teledex-rt"), "demo", "--out", str(tmp_path / "demo")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert demo.returncode == 0, demo.stderr[-2000:]
    assert "command stream digest" in demo.stdout
    assert (tmp_path / "demo" / "demo_arm.png").stat().st_size > 10_000
