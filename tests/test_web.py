"""The browser client: the real page in a real headless Chromium (Debian's package, driven by Playwright),
against the real link over HTTPS/WSS on loopback."""

from __future__ import annotations

import os
import shutil
import ssl
import time

import numpy as np
import pytest

pytest.importorskip("playwright")
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip("Debian's chromium is not installed (.ci/run installs it)", allow_module_level=True)

from playwright.sync_api import sync_playwright  # noqa: E402

from teledex_rt.link.server import LinkConfig, LinkListener, LinkServer  # noqa: E402
from conftest import free_port  # noqa: E402

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--ignore-certificate-errors"]
APP_M = np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], float)  # the app's re-axing (ARKitManager.swift)


class Samples(LinkListener):
    def __init__(self):
        self.got = []

    def on_sample(self, s):
        self.got.append(s)

    def wait(self, pred, timeout=5.0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            hits = [s for s in self.got if pred(s)]
            if hits:
                return hits[-1]
            time.sleep(0.02)
        last = self.got[-1] if self.got else None
        raise AssertionError(f"no such sample in {len(self.got)}; last: {last}")


@pytest.fixture
def cfgdir(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return tmp_path / "config" / "teledex-rt" / "web"


def start_link(web_port: int = 0):
    link = LinkServer(LinkConfig(host="127.0.0.1", port=0, web=True, web_port=web_port))
    samples = link.add_listener(Samples())
    link.start()
    return link, samples


@pytest.fixture
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def open_page(browser, url: str, vibrations: bool = False):
    # bypass_csp: the page forbids eval, which Playwright's wait_for_function uses
    ctx = browser.new_context(ignore_https_errors=True, bypass_csp=True, viewport={"width": 420, "height": 760})
    if vibrations:
        ctx.add_init_script("window.__vib = []; navigator.vibrate = (ms) => { window.__vib.push(ms); return true; };")
    page = ctx.new_page()
    page.goto(url)
    return ctx, page


def orient(ctx, page, alpha, beta, gamma):
    """Set the page's device orientation [deg] through the DevTools protocol (one session per page)."""
    cdp = getattr(page, "_teledex_cdp", None)
    if cdp is None:
        cdp = page._teledex_cdp = ctx.new_cdp_session(page)
    cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": alpha, "beta": beta, "gamma": gamma})
    return cdp


def w3c(alpha, beta, gamma) -> np.ndarray:
    """The W3C DeviceOrientation rotation (device axes in east-north-up), written independently."""
    a, b, g = np.radians([alpha, beta, gamma])
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    return np.array([[ca * cg - sa * sb * sg, -cb * sa, ca * sg + cg * sa * sb],
                     [cg * sa + ca * sb * sg, ca * cb, sa * sg - ca * cg * sb],
                     [-cb * sg, sb, cb * cg]])


def test_the_page_pairs_over_https_and_sends_the_apps_frames(browser, cfgdir):
    link, samples = start_link()
    try:
        url = link.web_url("127.0.0.1")
        # the certificate the page is served with is the install's, its fingerprint the one shown
        pem = ssl.get_server_certificate(("127.0.0.1", link.web_port))
        import hashlib

        der = ssl.PEM_cert_to_DER_cert(pem)
        assert hashlib.sha256(der).hexdigest() == link.web_fingerprint.replace(":", "").lower()
        assert oct((cfgdir / "key.pem").stat().st_mode & 0o777) == "0o600"
        ctx, page = open_page(browser, url)
        page.wait_for_function("document.getElementById('link').textContent === 'connected'")
        assert "ORIENTATION ONLY" in page.inner_text("#mode")  # headless: no WebXR AR, and it says so
        cdp = orient(ctx, page, 0, 90, 0)  # upright, facing north
        page.click("#start")
        page.wait_for_function("teledex.hasPose()")  # the first orientation is the start pose (the app's calibration)
        orient(ctx, page, 30, 90, 0)  # turned 30 deg to the left about the vertical
        page.locator("#deadman").dispatch_event("pointerdown")
        s = samples.wait(lambda s: s.button and abs(s.rotation[0, 1]) > 0.4)
        # the app's frame: M (R_t R_0^T) M^T, R = Q w3c(...) in the y-up world
        Q = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
        Rt, R0 = Q @ w3c(30, 90, 0), Q @ w3c(0, 90, 0)
        np.testing.assert_allclose(s.rotation, APP_M @ Rt @ R0.T @ APP_M.T, atol=1e-6)
        np.testing.assert_allclose(s.position, 0.0)  # orientation only: position held
        page.locator("#deadman").dispatch_event("pointerup")
        samples.wait(lambda s: not s.button and s.t > samples.got[-1].t - 1)
        page.click("#toggle")
        assert samples.wait(lambda s: s.toggle).toggle
        page.locator("#secondary").dispatch_event("pointerdown")
        assert samples.wait(lambda s: s.button_secondary).button_secondary
        # the iOS app's plain port keeps working beside it (one controller: this one is refused politely)
        assert link.port != link.web_port
        ctx.close()
        del cdp
    finally:
        link.stop()


def test_without_the_token_or_with_a_spent_one_the_browser_is_refused(browser, cfgdir):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    link, samples = start_link()
    try:
        url = link.web_url("127.0.0.1")
        base = url.split("#")[0]
        ctx, page = open_page(browser, base)  # no token: never even tries
        page.wait_for_function("document.getElementById('link').textContent.startsWith('not paired')")
        ctx.close()
        ctx, page = open_page(browser, url)  # pairs, spends the token
        page.wait_for_function("document.getElementById('link').textContent === 'connected'")
        refused0 = link.status().refused
        ctx2, page2 = open_page(browser, url)  # another browser with the same (spent) token
        page2.wait_for_function("document.getElementById('link').textContent.startsWith('refused')")
        assert link.status().refused > refused0
        ctx2.close()
        tls = ssl.create_default_context()
        tls.check_hostname, tls.verify_mode = False, ssl.CERT_NONE
        wss = f"wss://127.0.0.1:{link.web_port}/ws"
        for q, origin in ((f"?token={link.pairing.token}", None), ("?token=guess", f"https://127.0.0.1:{link.web_port}"),
                          ("?session=guess", f"https://127.0.0.1:{link.web_port}")):
            with pytest.raises(InvalidStatus) as e:
                connect(wss + q, ssl=tls, origin=origin, open_timeout=10).close()
            assert e.value.response.status_code == 403
        # a page from another site in the operator's browser: wrong Origin, refused before the token is read
        with pytest.raises(InvalidStatus):
            connect(wss + "?token=x", ssl=tls, origin="https://evil.example", open_timeout=10).close()
        assert not any(s.button for s in samples.got)
        ctx.close()
    finally:
        link.stop()


def test_vibrate_and_the_robots_state_reach_the_page(browser, cfgdir):
    link, samples = start_link()
    try:
        ctx, page = open_page(browser, link.web_url("127.0.0.1"), vibrations=True)
        page.wait_for_function("document.getElementById('link').textContent === 'connected'")
        orient(ctx, page, 0, 90, 0)
        page.click("#start")
        samples.wait(lambda s: True)
        assert link.vibrate(0.25, 0.8, 0.5)
        page.wait_for_function("window.__vib.length > 0")
        assert page.evaluate("window.__vib") == [250]
        assert link.notify_state("hold", "stale stream")
        page.wait_for_function("document.getElementById('robot').textContent === 'hold: stale stream'")
        ctx.close()
    finally:
        link.stop()


def test_the_page_reconnects_after_the_server_restarts(browser, cfgdir):
    port = free_port()
    link, samples = start_link(web_port=port)
    ctx, page = open_page(browser, link.web_url("127.0.0.1"))
    try:
        page.wait_for_function("document.getElementById('link').textContent === 'connected'")
        orient(ctx, page, 0, 90, 0)
        page.click("#start")
        samples.wait(lambda s: True)
        link.stop()
        page.wait_for_function("document.getElementById('link').textContent !== 'connected'")
        link, samples = start_link(web_port=port)  # a new start: a new token; the page's session key still works
        page.wait_for_function("document.getElementById('link').textContent === 'connected'", timeout=10_000)
        samples.wait(lambda s: True)
    finally:
        ctx.close()
        link.stop()


def test_the_webxr_pose_conversion_is_the_apps_formula(browser, cfgdir):
    """Synthetic WebXR viewer transforms through the page's own function, against the app's formula
    applied to the ARKit camera transform of the same motion (the camera axes differ by a fixed turn)."""
    import pinocchio as pin

    link, _ = start_link()
    try:
        ctx, page = open_page(browser, link.web_url("127.0.0.1"))
        rng = np.random.default_rng(3)
        R_fix = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float)  # ARKit camera axes in the viewer's (portrait)
        for _ in range(20):
            T0 = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
            Tt = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
            js = page.evaluate("([a, b]) => teledex.appPose(teledex.poseFromMatrix(a), teledex.poseFromMatrix(b))",
                               [Tt.homogeneous.T.ravel().tolist(), T0.homogeneous.T.ravel().tolist()])
            # the app: C = M T_cam(0); sent = M T_cam(t) C^-1, T_cam = T_viewer R_fix
            Mh = pin.SE3(APP_M, np.zeros(3))
            fix = pin.SE3(R_fix, np.zeros(3))
            sent = Mh * (Tt * fix) * (Mh * (T0 * fix)).inverse()
            np.testing.assert_allclose(np.array(js["rotation"]).T, sent.rotation, atol=1e-9)  # columns on the wire
            np.testing.assert_allclose(js["position"], sent.translation, atol=1e-9)
        ctx.close()
    finally:
        link.stop()


def test_serve_web_prints_the_page_url_and_the_certificate(cfgdir, tmp_path):
    import subprocess
    import sys

    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "teledex_rt.cli", "serve", "--web", "--host", "127.0.0.1", "--port", "0",
                        "--web-port", "0", "--duration", "0.5", "--no-qr"], capture_output=True, text=True,
                       timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    assert "https://127.0.0.1:" in r.stdout and "#t=" in r.stdout and "SHA-256 fingerprint" in r.stdout
    assert not list(cfgdir.glob("sessions*.json"))  # nothing paired, nothing kept


def test_the_screenshot_example_runs(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "web.png"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, os.path.join(root, "examples", "web_client_screenshots.py"), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 20_000
