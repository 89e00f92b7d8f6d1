"""The dashboard in real headless Chromium, against a real lockstep stack (sim + controller).

Checks: the page connects and shows the robot, the scene and the plots (pixels, not a blank
canvas, and the GUI elements); a push driven through the page (a slider moved with the keyboard,
the Push button clicked) arrives on ``operator/wrench``; a control whose service is down says so;
the dashboard keeps working when the controller dies and comes back.
"""

from __future__ import annotations

import io
import json
import re
import threading
import time
import urllib.request

import numpy as np
import pytest
from cdp_browser import Browser, chromium_binary

from a3cqp.v1 import control_pb2
from services.common.bus import Bus
from services.common.net import free_tcp_port

pytestmark = [
    pytest.mark.system,  # a stack and headless chromium
    pytest.mark.skipif(chromium_binary() is None,
                       reason="no chromium binary (apt-get install -y chromium; "
                              "deploy/install.sh --test installs it)"),
]

TEXT = "document.body.textContent"


def row_js(service: str, word: str) -> str:
    """JS: the health table row of ``service`` contains ``word``."""
    return (f"Array.from(document.querySelectorAll('tr')).some(r => r.cells.length > 1 && "
            f"r.cells[0].textContent.trim() === {json.dumps(service)} && "
            f"r.cells[1].textContent.includes({json.dumps(word)}))")


def button_js(label: str) -> str:
    """JS: an enabled button whose text is ``label`` is on the page."""
    return (f"Array.from(document.querySelectorAll('button')).some("
            f"e => e.textContent.trim() === {json.dumps(label)} && !e.disabled)")


def step_after(step: int) -> str:
    """JS: the banner's step counter is past ``step``."""
    return f"(() => {{ const m = {TEXT}.match(/step (\\d+)/); return m && +m[1] > {step}; }})()"


def banner_step(browser) -> int:
    text = browser.eval(TEXT)
    m = re.search(r"step (\d+)", text)
    return int(m.group(1)) if m else -1


def image(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


@pytest.fixture
def stack(router, cfg, services):
    controller = services.start(["controller"], router)
    controller.wait_for_line("waiting for state/joints", 60)
    port = free_tcp_port()
    dashboard = services.start(["dashboard", "--port", str(port)], router)
    sim = services.start(["sim", "--scene", "peg_in_hole"], router)
    dashboard.wait_for_line("serving on", 60)
    line = dashboard.wait_for_line("dashboard: serving on", 60)
    assert f"http://127.0.0.1:{port}" in line
    return {"router": router, "cfg": cfg, "services": services, "controller": controller, "sim": sim,
            "dashboard": dashboard, "url": f"http://127.0.0.1:{port}/"}


def assert_served_offline(url: str) -> None:
    """The page's scripts and styles come from the dashboard itself (no CDN: works offline)."""
    with urllib.request.urlopen(url, timeout=30) as r:
        page = r.read().decode(errors="replace")
    assert "<html" in page.lower()
    links = re.findall(r"""(?:src|href)=["']([^"']+)["']""", page)
    assert links and not [u for u in links if "//" in u], links


def test_dashboard_in_chromium(stack, tmp_path):
    cfg = stack["cfg"]
    assert_served_offline(stack["url"])
    wrenches: list = []
    got = threading.Event()
    probe = Bus("probe-dashboard-test", cfg, health=False)

    def on_wrench(msg, _key):
        wrenches.append(msg)
        if msg.source == "dashboard" and msg.wrench[0] > 0:
            got.set()

    probe.subscribe(probe.keys.operator_wrench, control_pb2.OperatorWrench, on_wrench)
    browser = Browser(stack["url"])
    try:
        # connected, the bus seen, the robot and the plots there
        browser.wait_js(f"{TEXT}.includes('services up') && {TEXT}.includes('weights (stacked) · z')", 60,
                        "the client to connect and the GUI to arrive")
        browser.wait_js(step_after(banner_step(browser)), 30, "the step counter to advance")
        assert browser.eval("document.querySelectorAll('canvas').length") >= 4   # 3D view + 3 uPlots
        assert browser.eval("document.querySelectorAll('.uplot').length") == 3
        for label in ("Local axis", "Health", "Controls"):
            assert label in browser.eval(TEXT)
        browser.wait_js(f"{TEXT}.includes('t [s]')", 10)
        deadline = time.monotonic() + 30
        while True:  # the robot's meshes may still be streaming in: screenshot until drawn or timeout
            png = browser.screenshot()
            img = image(png)
            h, w, _ = img.shape
            view = img[:, : int(w * 0.7)]                   # the 3D viewport (the panel is on the right)
            background = np.median(view.reshape(-1, 3), axis=0)
            differs = np.abs(view - background).sum(axis=2) > 30
            if differs.mean() > 0.05 or time.monotonic() > deadline:
                break
        (tmp_path / "dashboard.png").write_bytes(png)
        assert differs.mean() > 0.05, f"3D view nearly blank: {differs.mean():.3f} of it differs"
        assert len(np.unique(view.reshape(-1, 3), axis=0)) > 200, "3D view has too few colours"
        panel = img[:, int(w * 0.7):]
        blue = (panel[..., 2] > panel[..., 0] + 40) & (panel[..., 2] > panel[..., 1] + 20)
        assert blue.sum() > 2000, f"no filled weight plot in the panel ({blue.sum()} blue pixels)"

        assert browser.click_text("Health")
        browser.wait_js(row_js("sim", "up") + " && " + row_js("controller", "up"), 30,
                        "sim and controller up")

        # a control whose service is not running says so (no job in this stack)
        assert browser.click_text("Controls")
        browser.wait_js(f"{TEXT}.includes('`job` is not running') || {TEXT}.includes('job is not running')",
                        10, "the panel to say the job controls cannot act")
        assert browser.eval("Array.from(document.querySelectorAll('button')).find("
                            "e => e.textContent.trim() === 'Start job').disabled")

        # a push through the page: Fx slider +5 N with the keyboard, then the Push button
        browser.wait_js("document.querySelectorAll('[role=slider]').length >= 3", 10)
        browser.eval("document.querySelectorAll('[role=slider]')[0].focus()")
        for _ in range(10):
            browser.press("ArrowRight", "ArrowRight", 39)
        browser.wait_js("document.querySelectorAll('[role=slider]')[0].getAttribute('aria-valuenow') == '5'",
                        10, "the Fx slider at 5 N")
        assert browser.click_text("Push")
        assert got.wait(15), f"no operator/wrench from the page; got {wrenches}"
        push = next(m for m in wrenches if m.source == "dashboard" and m.wrench[0] > 0)
        assert list(push.wrench) == pytest.approx([5.0, 0, 0, 0, 0, 0])
        assert push.duration_s > 0
        browser.wait_js(f"{TEXT}.includes('push sent')", 10)

        # the controller dies and comes back: the dashboard shows it and keeps working
        assert browser.click_text("Health")
        stack["controller"].stop()
        browser.wait_js(row_js("controller", "DOWN"), 30, "the controller shown down")
        restarted = stack["services"].start(["controller"], stack["router"])
        restarted.wait_for_line("waiting for state/joints", 60)
        browser.wait_js(row_js("controller", "up"), 30, "the controller shown up again")
        browser.wait_js(step_after(banner_step(browser)), 60, "the step counter to advance after the restart")
        got.clear()
        wrenches.clear()
        assert browser.click_text("Controls")
        browser.wait_js(button_js("Push"), 10, "the Push button")
        assert browser.click_text("Push")
        assert got.wait(15), "no operator/wrench after the controller came back"
        assert stack["dashboard"].proc.poll() is None
    finally:
        browser.close()
        probe.close()
    out = stack["dashboard"].output      # (websockets logs the browser's idle preconnects: not ours)
    assert "render tick failed" not in out and "services/dashboard/" not in out, out[-3000:]
