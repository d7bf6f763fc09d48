"""Headless Chromium for tests, driven over the Chrome DevTools Protocol (``websockets``' sync client).

:func:`find_chromium` finds Debian's ``chromium`` (or Chrome); :class:`Chromium` starts it once with an
empty profile and no network services of its own, opens pages, evaluates JavaScript and takes
screenshots. Tests skip when no browser is installed (``apt-get install chromium``).
"""

from __future__ import annotations

import base64
import itertools
import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--enable-unsafe-swiftshader", "--mute-audio", "--hide-scrollbars",
         "--disable-crash-reporter")


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    return None


class Page:
    """One tab: ``evaluate`` JavaScript (promises awaited), ``navigate``, ``screenshot`` (PNG bytes)."""

    def __init__(self, browser: Chromium, session: str) -> None:
        self.browser, self.session = browser, session

    def send(self, method: str, params: dict | None = None, timeout: float = 60.0) -> dict:
        return self.browser.send(method, params, session=self.session, timeout=timeout)

    def navigate(self, url: str, timeout: float = 60.0) -> None:
        self.send("Page.navigate", {"url": url}, timeout)
        self.wait_for("document.readyState === 'complete'", timeout)

    def evaluate(self, expression: str, timeout: float = 60.0):
        r = self.send("Runtime.evaluate", {"expression": expression, "awaitPromise": True, "returnByValue": True},
                      timeout)
        if "exceptionDetails" in r:
            raise RuntimeError(f"javascript error: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 60.0, poll: float = 0.1):
        """Poll ``expression`` until it is truthy; returns its value (TimeoutError after ``timeout`` s)."""
        end = time.monotonic() + timeout
        while True:
            value = self.evaluate(expression, timeout)
            if value:
                return value
            if time.monotonic() > end:
                raise TimeoutError(f"timed out waiting for {expression!r}")
            time.sleep(poll)

    def screenshot(self) -> bytes:
        return base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"])

    def close(self) -> None:
        self.browser.send("Target.closeTarget", {"targetId": self.target})


class Chromium:
    """A headless Chromium process and its DevTools websocket."""

    def __init__(self, exe: str, width: int = 960, height: int = 600) -> None:
        from websockets.sync.client import connect

        self.profile = Path(tempfile.mkdtemp(prefix="anchorhoi-chromium-"))
        self.proc = subprocess.Popen([exe, *FLAGS, f"--user-data-dir={self.profile}", "--remote-debugging-port=0",
                                      f"--window-size={width},{height}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.size = (width, height)
        port_file = self.profile / "DevToolsActivePort"
        end = time.monotonic() + 60
        while not (port_file.is_file() and len(port_file.read_text().split()) >= 2):
            if self.proc.poll() is not None or time.monotonic() > end:
                err = self.proc.stderr.read().decode(errors="replace")[-1500:] if self.proc.stderr else ""
                self.close()
                raise RuntimeError(f"chromium did not start: {err}")
            time.sleep(0.05)
        port, path = port_file.read_text().split()[:2]
        self.ws = connect(f"ws://127.0.0.1:{port}{path}", max_size=None, open_timeout=30)
        self.ids = itertools.count(1)

    def send(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 60.0) -> dict:
        msg_id = next(self.ids)
        msg = {"id": msg_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self.ws.send(json.dumps(msg))
        end = time.monotonic() + timeout
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.01, end - time.monotonic())))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def new_page(self, url: str = "about:blank") -> Page:
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        page = Page(self, session)
        page.target = target
        w, h = self.size
        page.send("Emulation.setDeviceMetricsOverride", {"width": w, "height": h, "deviceScaleFactor": 1,
                                                         "mobile": False})
        if url != "about:blank":
            page.navigate(url)
        return page

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            try:
                self.send("Browser.close", timeout=10)
            except Exception:  # noqa: BLE001 - the browser may already be gone
                pass
            ws.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


# ------------------------------------------------------------------ what a user sees (tests + examples)
VIDEO_STATE = """new Promise(resolve => {
  const v = document.querySelector('video');
  if (!v) { resolve(null); return; }
  const done = () => resolve({readyState: v.readyState, duration: v.duration, width: v.videoWidth,
                              error: v.error ? v.error.message || String(v.error.code) : null});
  if (v.readyState >= 2) { done(); return; }
  v.addEventListener('loadeddata', done); v.addEventListener('error', done);
  v.muted = true; v.preload = 'auto'; v.load();
  setTimeout(done, 30000);
})"""


def report_video(browser: Chromium, report_html: Path) -> dict:
    """Open ``report.html`` and wait for its ``<video>`` to decode: ``readyState``, ``duration`` (s),
    ``width``, ``error``, and ``linked``: the local files the page's src/href attributes name."""
    from urllib.parse import unquote, urlparse

    page = browser.new_page(Path(report_html).as_uri())
    try:
        state = page.evaluate(VIDEO_STATE, timeout=60) or {"readyState": 0, "duration": 0, "width": 0,
                                                            "error": "no <video>"}
        urls = page.evaluate("[...document.querySelectorAll('[src],[href]')].map(e => e.src || e.href)")
        state["linked"] = [Path(unquote(urlparse(u).path)) for u in urls if u.startswith("file:")]
        return state
    finally:
        page.close()


def skin_mask(img_bgr):
    """Mask of the web viewer's skin colour (red well above blue); floor, sky, panel and object are not."""
    b, r = img_bgr[..., 0].astype(int), img_bgr[..., 2].astype(int)
    return (r - b > 40) & (r > 60)


def expected_region(run, replay, width: int, height: int, margin: int = 60) -> tuple[int, int, int, int]:
    """Pixel box (x0, y0, x1, y1) of the human's bodies over the whole run, seen from the web viewer's
    start camera (its pose and vertical fov) in a ``width`` x ``height`` page."""
    import mujoco
    import numpy as np

    from anchorhoi_sim.conventions import quat_to_mat
    from anchorhoi_sim.viewer.web import camera_view

    data = mujoco.MjData(run.model)
    data.qpos[:] = run.motion.qpos[0]
    mujoco.mj_forward(run.model, data)
    c, q, fovy = camera_view(run.model, data, replay.cam)
    f = 0.5 * height / np.tan(0.5 * fovy)
    p = (run.motion.body_pos.reshape(-1, 3) - c) @ quat_to_mat(q)          # OpenCV camera axes
    u, v = width / 2 + f * p[:, 0] / p[:, 2], height / 2 + f * p[:, 1] / p[:, 2]
    return int(u.min()) - margin, int(v.min()) - margin, int(u.max()) + margin, int(v.max()) + margin


def _pixels_changed(a, b, threshold: int = 40) -> int:
    """Pixels whose colour differs by more than ``threshold`` in some channel between two screenshots."""
    import numpy as np

    return int((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > threshold).sum())


def web_viewer_check(browser: Chromium, run, replay, timeout: float = 90.0) -> dict:
    """Open the web viewer, wait for the human to be drawn, scrub to the last frame with the keyboard on
    the timeline slider (End), and measure: ``skin_inside`` / ``skin_total`` skin pixels (inside the
    expected region / anywhere) before scrubbing, ``frame_after`` (the server's frame after End),
    ``changed`` pixels in the region after scrubbing, ``skin_inside_after``."""
    import cv2
    import numpy as np

    W, H = browser.size

    def shot(page):
        return cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)

    page = browser.new_page(replay.url)
    try:
        x0, y0, x1, y1 = expected_region(run, replay, W, H)
        inside = np.zeros((H, W), bool)
        inside[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = True
        end = time.monotonic() + timeout
        still = 0                          # software WebGL: wait for the human, then for the view to settle
        previous = None                    # (meshes and the start camera arrive in many messages)
        while True:
            first = shot(page)
            still = still + 1 if previous is not None and _pixels_changed(first, previous) < 200 else 0
            if (still >= 2 and skin_mask(first)[inside].sum() > 2000) or time.monotonic() > end:
                break
            previous = first
            time.sleep(0.5)
        skin = skin_mask(first)
        page.evaluate("document.querySelector('[role=slider]').focus()")
        for kind in ("keyDown", "keyUp"):
            page.send("Input.dispatchKeyEvent", {"type": kind, "key": "End", "code": "End", "windowsVirtualKeyCode": 35})
        last_frame = run.motion.num_frames - 1
        end = time.monotonic() + 30
        while replay.frame != last_frame and time.monotonic() < end:
            time.sleep(0.1)
        end = time.monotonic() + 30
        while True:
            last = shot(page)
            changed = (np.abs(last.astype(int) - first.astype(int)).max(axis=2) > 40) & inside
            if changed.sum() > 500 or time.monotonic() > end:
                break
            time.sleep(0.5)
        return {"skin_inside": int(skin[inside].sum()), "skin_total": int(skin.sum()),
                "frame_after": int(replay.frame), "slider_after": int(replay.slider.value),
                "changed": int(changed.sum()), "skin_inside_after": int(skin_mask(last)[inside].sum()),
                "region": (x0, y0, x1, y1)}
    finally:
        page.close()
