"""A tutorial as a student runs it: JupyterLab in headless Chromium, all cells, screenshots checked.

Starts `.venv/bin/jupyter lab` on 127.0.0.1 (random free port, a token, LEGO_TINY=1 and its own runs,
runtime and settings folders), opens a copy of tutorial 6 in the system Chromium through Selenium and
Debian's chromedriver (nothing downloads a browser), runs every cell and checks from screenshots that
the recorded 3D view, the live meshcat view beside the `k` slider (the copy sets LIVE_VIEWER = True,
which the notebook tests skip) and a matplotlib figure are drawn, and that moving the slider redraws
the live view. Every process it started (the server, its kernel, the kernel's meshcat server, the
browser and its driver) is stopped at the end, and the test fails if one survives.

Skipped, saying why, where Chromium, chromedriver or Selenium is missing
(`apt-get install -y chromium chromium-driver`; Selenium is in the `dev` extra).
"""

from __future__ import annotations

import io
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import nbformat
import numpy as np
import pytest

pytestmark = pytest.mark.browser
ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "notebooks" / "06_inside_the_model.ipynb"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader", "--disable-extensions", "--mute-audio", "--window-size=1400,1000"]
RUN_TIMEOUT_S = 240  # all cells of tutorial 6 on the tiny configuration (about 30 s alone on a laptop core)


def _tools() -> tuple[str, str]:
    chromium = next((p for p in (shutil.which(c) for c in ("chromium", "chromium-browser")) if p), None)
    driver = shutil.which("chromedriver") or ("/usr/bin/chromedriver" if Path("/usr/bin/chromedriver").exists() else None)
    missing = [name for name, path in (("chromium", chromium), ("chromedriver", driver)) if path is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not found (apt-get install -y chromium chromium-driver)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[dev]')")
    jupyter = Path(sys.executable).with_name("jupyter")
    if not jupyter.is_file():
        pytest.skip(f"{jupyter}: no jupyter next to the test interpreter")
    return chromium, driver


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tree(pid: int) -> set[int]:
    """pid and all its descendants now (by /proc, through psutil)."""
    import psutil

    try:
        proc = psutil.Process(pid)
        return {pid} | {c.pid for c in proc.children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def _alive(pids: set[int]) -> dict[int, str]:
    import psutil

    out = {}
    for pid in pids:
        try:
            p = psutil.Process(pid)
            if p.status() != psutil.STATUS_ZOMBIE:
                out[pid] = " ".join(p.cmdline())[:160]
        except psutil.NoSuchProcess:
            pass
    return out


def _signal(pids, sig) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def _stop(pids: set[int], timeout: float = 10.0) -> dict[int, str]:
    """SIGTERM each of our pids still alive, then SIGKILL; returns what survived SIGTERM."""
    _signal(_alive(pids), signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while _alive(pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    stubborn = _alive(pids)
    _signal(stubborn, signal.SIGKILL)
    return stubborn


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(np.int16)


def _coloured(img: np.ndarray) -> float:
    """Share of clearly coloured (saturated) pixels: the part palette, not the grey/white background."""
    return float(((img.max(-1) - img.min(-1)) > 60).mean())


def _drawn(img: np.ndarray) -> float:
    """Share of pixels that differ from the image's most common colour (its background)."""
    flat = img.reshape(-1, 3)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[counts.argmax()]
    return float((np.abs(flat - background).max(-1) > 30).mean())


@pytest.fixture
def lab(tmp_path):
    """A JupyterLab server on 127.0.0.1 serving a copy of tutorial 6; yields (url, token, notebook name, pids)."""
    _tools()
    root = tmp_path / "lab"
    root.mkdir()
    nb = nbformat.read(TUTORIAL, as_version=4)
    for cell in nb.cells:  # the live viewer is what the notebook tests cannot open; the browser can
        cell.source = cell.source.replace("LIVE_VIEWER = not TINY", "LIVE_VIEWER = True")
    assert any("LIVE_VIEWER = True" in c.source for c in nb.cells), "tutorial 6 has no LIVE_VIEWER switch"
    nbformat.write(nb, root / "tutorial.ipynb")
    settings = tmp_path / "settings" / "@jupyterlab" / "notebook-extension"
    settings.mkdir(parents=True)
    (settings / "tracker.jupyterlab-settings").write_text(json.dumps({"windowingMode": "none"}))  # render every cell
    port, token = _free_port(), secrets.token_hex(16)
    env = {**os.environ, "LEGO_TINY": "1", "LEGO_RUNS_DIR": str(tmp_path / "runs"), "OMP_NUM_THREADS": "1",
           "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"), "JUPYTERLAB_SETTINGS_DIR": str(tmp_path / "settings"),
           "JUPYTERLAB_WORKSPACES_DIR": str(tmp_path / "workspaces"), "IPYTHONDIR": str(tmp_path / "ipython")}
    log = open(tmp_path / "jupyter.log", "w")
    server = subprocess.Popen(
        [str(Path(sys.executable).with_name("jupyter")), "lab", "--no-browser", "--ip=127.0.0.1", f"--port={port}",
         f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}", "--expose-app-in-browser",
         "--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
         "--LabApp.extension_manager=readonly", "--ServerApp.terminals_enabled=False"]
        + (["--allow-root"] if os.geteuid() == 0 else []),
        env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    pids = {server.pid}
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"jupyter lab did not start: {(tmp_path / 'jupyter.log').read_text()[-3000:]}")
            time.sleep(0.5)
        yield url, token, "tutorial.ipynb", pids, server
    finally:
        pids |= _tree(server.pid)
        try:  # the server's own shutdown stops its kernels (and with them their meshcat servers)
            req = urllib.request.Request(f"{url}/api/shutdown?token={token}", method="POST")
            urllib.request.urlopen(req, timeout=10).close()
            server.wait(timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            pass
        stubborn = _stop(pids)
        if server.poll() is None:
            server.kill()
        server.wait(timeout=10)
        log.close()
        assert not _alive(pids), f"processes left running: {_alive(pids)}"
        assert not stubborn, f"needed SIGKILL: {stubborn}"


def _run_all(driver, timeout: float) -> list[dict]:
    """Run every cell of the open notebook through JupyterLab's own command; returns the error outputs."""
    from selenium.webdriver.support.ui import WebDriverWait

    ready = ("const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;"
             "return !!(w && w.content && w.sessionContext && w.sessionContext.session"
             " && w.sessionContext.session.kernel && w.context.isReady"
             " && w.sessionContext.session.kernel.status === 'idle');")
    WebDriverWait(driver, 120, poll_frequency=0.5).until(lambda d: d.execute_script(ready))
    driver.execute_script("window.jupyterapp.commands.execute('notebook:run-all-cells');")
    state = ("const w = window.jupyterapp.shell.currentWidget;"
             "const cells = w.content.widgets.filter(c => c.model.type === 'code');"
             "return {status: w.sessionContext.session.kernel.status,"
             " counts: cells.map(c => c.model.executionCount),"
             " errors: cells.flatMap(c => c.model.outputs.toJSON().filter(o => o.output_type === 'error'))};")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = driver.execute_script(state)
        if s["errors"] or (s["status"] == "idle" and all(c is not None for c in s["counts"])):
            time.sleep(2.0)  # let the last outputs (figures, iframes) render
            return driver.execute_script(state)["errors"]
        time.sleep(1.0)
    pytest.fail(f"cells still running after {timeout:.0f} s: execution counts {driver.execute_script(state)['counts']}")


def _shot(driver, element, name: str | None = None) -> np.ndarray:
    """Screenshot of one element, scrolled into view; kept as <name>.png in $LEGO_BROWSER_SHOTS when set."""
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", element)
    time.sleep(1.0)
    data = element.screenshot_as_png
    if name and os.environ.get("LEGO_BROWSER_SHOTS"):
        out = Path(os.environ["LEGO_BROWSER_SHOTS"])
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{name}.png").write_bytes(data)
    return _png(data)


def test_tutorial_runs_and_draws_in_jupyterlab(lab, tmp_path, monkeypatch):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    chromium, chromedriver = _tools()
    url, token, name, pids, server = lab
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS + [f"--user-data-dir={tmp_path / 'chromium-profile'}"]:
        options.add_argument(flag)
    monkeypatch.setenv("SE_OFFLINE", "true")  # Selenium Manager must not look for (or fetch) a browser
    service = Service(executable_path=chromedriver, log_output=str(tmp_path / "chromedriver.log"))
    driver = webdriver.Chrome(service=service, options=options)
    pids |= _tree(service.process.pid)
    try:
        driver.get(f"{url}/lab/tree/{name}?token={token}")
        errors = _run_all(driver, RUN_TIMEOUT_S)
        pids |= _tree(server.pid)  # the kernel and its meshcat server exist now
        assert errors == [], f"cells raised: {[(e['ename'], e['evalue']) for e in errors]}"

        # a matplotlib figure: the first rendered PNG output, not blank
        figures = driver.find_elements(By.CSS_SELECTOR, ".jp-RenderedImage img")
        assert figures, "no matplotlib figure was rendered"
        fig = _shot(driver, figures[0], "figure")
        assert fig.shape[0] > 100 and fig.shape[1] > 100, f"figure of {fig.shape[:2]} pixels"
        assert _drawn(fig) > 0.02, f"the figure is blank ({_drawn(fig):.1%} drawn)"

        # the 3D views: the recorded scene (srcdoc iframe) and the live meshcat viewer under the slider
        frames = driver.find_elements(By.CSS_SELECTOR, ".jp-OutputArea-output iframe")
        recorded = [f for f in frames if f.get_attribute("srcdoc")]
        live = [f for f in frames if (f.get_attribute("src") or "").startswith("http://127.0.0.1")]
        assert recorded and live, f"expected a recorded and a live 3D view, found {len(recorded)} and {len(live)}"
        WebDriverWait(driver, 30, poll_frequency=1).until(lambda d: _coloured(_shot(d, recorded[0])) > 0.005)
        scene = _shot(driver, recorded[0], "recorded_3d")
        assert _drawn(scene) > 0.02 and _coloured(scene) > 0.005, "the recorded 3D view shows no coloured blocks"
        WebDriverWait(driver, 30, poll_frequency=1).until(lambda d: _coloured(_shot(d, live[0])) > 0.005)
        before = _coloured(_shot(driver, live[0], "live_3d_all_parts"))

        # the k slider: Home moves it to k = 1, the live view must redraw with (far) fewer blocks
        handle = driver.find_element(By.CSS_SELECTOR, ".widget-slider .noUi-handle, .widget-slider [role=slider]")
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", handle)
        handle.click()
        handle.send_keys(Keys.HOME)
        readout = driver.find_element(By.CSS_SELECTOR, ".widget-readout")
        WebDriverWait(driver, 20).until(lambda d: readout.text.strip() == "1")
        WebDriverWait(driver, 30, poll_frequency=1).until(lambda d: _coloured(_shot(d, live[0])) < 0.7 * before)
        _shot(driver, live[0], "live_3d_k1")
        driver.save_screenshot(str(Path(os.environ.get("LEGO_BROWSER_SHOTS") or tmp_path) / "page.png"))
    finally:
        driver.quit()
        pids |= _tree(server.pid)
