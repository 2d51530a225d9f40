"""`teledex-rt bench`: runs every suite quick, writes its report, and its regression gate works."""

import json
import os
import subprocess
import sys

import pytest

from teledex_rt.bench import check


def test_bench_quick_writes_results_report_and_plots(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    r = subprocess.run([sys.executable, "-m", "teledex_rt.cli", "bench", "--quick", "--out", str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads((tmp_path / "results.json").read_text())
    for name in ("link", "e2e", "loop", "arm", "hand"):
        suite = doc["suites"][name]
        assert "error" not in suite and "skipped" not in suite, suite.get("error") or suite.get("skipped")
        assert suite["table"] and suite["headline"]
    report = (tmp_path / "report.md").read_text()
    assert "## link" in report and "## hand" in report and "Machine:" in report
    assert (tmp_path / "latency_cdf.png").stat().st_size > 10_000
    assert (tmp_path / "loop_period.png").stat().st_size > 10_000


def test_check_fails_on_a_regressed_ratio_and_passes_within_the_margin(tmp_path):
    base = tmp_path / "baseline.json"
    base.write_text(json.dumps({"margin": 0.5, "ratios": {"a": 1.0, "b": 2.0, "gone": 1.0}}))
    ok = {"s": {"ratios": {"a": 1.4, "b": 2.9}}}
    assert check(ok, str(base)) == []
    bad = {"s": {"ratios": {"a": 1.6, "b": 1.0}}}
    failures = check(bad, str(base))
    assert len(failures) == 1 and failures[0].startswith("a: 1.60 > baseline 1.00")
    with pytest.raises(Exception, match="--check"):
        check(ok, str(tmp_path / "missing.json"))


def test_committed_baseline_is_valid():
    path = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "baseline.json")
    base = json.load(open(path))
    assert 0 < base["margin"] <= 2 and base["ratios"]
    assert all(isinstance(v, float) and v > 0 for v in base["ratios"].values())
