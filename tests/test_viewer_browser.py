"""``robotmdm serve`` in a real browser: headless Chromium (Debian's ``chromium``, driven by
Playwright with ``executable_path``; Playwright's own browsers are never downloaded) loads the page,
types a prompt, presses Generate, waits for playback and the tracked numbers, and checks that the
3D view moves between two screenshots. Skips where Playwright or Chromium is absent.

Set ``ROBOTMDM_VIEWER_SCREENSHOT=docs/img/viewer.png`` to keep the screenshot.
"""

import io
import json
import os
import re
import shutil
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium)"
)
sync_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from robotmdm.learn.app.serve import ServeConfig, make_server

    cfg = ServeConfig(port=0, text_cache=str(tmp_path_factory.mktemp("serve") / "texts.npz"), seconds=3.0)
    srv = make_server(cfg)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


def _canvas(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("#view canvas").screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def test_api_refuses_bad_requests(server):
    req = urllib.request.Request(f"{server}/api/generate", data=json.dumps({"prompt": "", "model": "MDM"}).encode())
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req)
    assert err.value.code == 400 and "prompt" in json.loads(err.value.read())["error"]


def test_prompt_to_playback_in_chromium(server, tmp_path):
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
        )
        page = browser.new_page(viewport={"width": 1100, "height": 620})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server)
        page.wait_for_function("window.viewerState && window.viewerState.ready", timeout=20_000)
        page.fill("#prompt", "a person waves with the right hand")
        page.select_option("#model", "RobotMDM")
        page.click("#generate")
        # Playback of the generated motion, then the simulated robot and its numbers.
        page.wait_for_function("window.viewerState.firstMotionMs !== null", timeout=60_000)
        first_ms = page.evaluate("window.viewerState.firstMotionMs")
        page.wait_for_function("window.viewerState.tracked", timeout=60_000)
        page.wait_for_timeout(300)
        a = _canvas(page)
        page.wait_for_timeout(700)
        b = _canvas(page)
        shot = os.environ.get("ROBOTMDM_VIEWER_SCREENSHOT") or str(tmp_path / "viewer.png")
        page.screenshot(path=shot)
        realism = page.text_content("#realism")
        err_lower = page.text_content("#err_lower_dof_deg")
        fell = page.text_content("#fell")
        status = page.text_content("#status")
        browser.close()
    print(f"first motion on screen {first_ms / 1000:.2f} s after Generate")
    assert not errors, errors
    assert "error" not in status
    assert re.fullmatch(r"-?\d+\.\d{3}", realism) and re.fullmatch(r"\d+\.\d{3}", err_lower)
    assert fell.startswith(("no", "yes"))
    # The robots move: a visible part of the view changes between the two frames.
    changed = np.abs(a - b).max(axis=-1) > 10
    assert changed.mean() > 1e-3
    assert a.std() > 5  # not a blank canvas
