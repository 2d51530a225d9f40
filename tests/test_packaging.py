"""`pip install teledex-rt` (a wheel, no checkout) runs the embedded demo and finds every resource."""

import os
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
    assert "teledex_rt/data/demo_trace.jsonl" in names


def test_an_installed_wheel_runs_the_demo_outside_the_checkout(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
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
