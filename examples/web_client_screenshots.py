"""The browser client's page in its states, in a real headless Chromium against a real link:
waiting to start, driving (deadman held, robot tracking), and refused (a spent token). Writes one
PNG side by side (default docs/web_client.png). Needs Debian's chromium and Playwright (the test extra).

    python examples/web_client_screenshots.py [--out docs/web_client.png]
"""

import argparse
import os
import shutil
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "web_client.png"))
    args = ap.parse_args()
    os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp()  # a throwaway certificate and session store
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from playwright.sync_api import sync_playwright

    from teledex_rt.link.server import LinkConfig, LinkServer

    link = LinkServer(LinkConfig(host="127.0.0.1", port=0, web=True, web_port=0))
    link.start()
    url = link.web_url("127.0.0.1")
    shots = []
    flags = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--ignore-certificate-errors"]
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=shutil.which("chromium") or "/usr/bin/chromium", args=flags)
            ctx = b.new_context(ignore_https_errors=True, bypass_csp=True, viewport={"width": 390, "height": 700})
            page = ctx.new_page()
            page.goto(url)
            page.wait_for_function("document.getElementById('link').textContent === 'connected'")
            shots.append(("paired, before Start", page.screenshot()))
            cdp = ctx.new_cdp_session(page)
            cdp.send("DeviceOrientation.setDeviceOrientationOverride", {"alpha": 0, "beta": 90, "gamma": 0})
            page.click("#start")
            page.locator("#deadman").dispatch_event("pointerdown")
            link.notify_state("tracking", "")
            time.sleep(0.3)
            shots.append(("deadman held, robot tracking", page.screenshot()))
            ctx2 = b.new_context(ignore_https_errors=True, bypass_csp=True, viewport={"width": 390, "height": 700})
            page2 = ctx2.new_page()
            page2.goto(url)  # the same token again: spent
            page2.wait_for_function("document.getElementById('link').textContent.startsWith('refused')")
            shots.append(("another browser, spent token", page2.screenshot()))
            b.close()
    finally:
        link.stop()
    import io

    fig, axes = plt.subplots(1, len(shots), figsize=(4 * len(shots), 7.6))
    for ax, (title, png) in zip(axes, shots):
        ax.imshow(plt.imread(io.BytesIO(png)))
        ax.set_title(title, fontsize=11)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {os.path.abspath(args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
