"""Browser-test helpers for the ``facecap label`` pages (set-up and review), imported by their
tests: Debian's chromium driven headless by Playwright (its own browser download cannot be
reached here; ``make test`` installs chromium with apt), and ``facecap label`` run as a
subprocess on a free port, waited for by its printed URL (no sleeps).

    from label_browser import browser, LabelServer    # noqa: F401  (browser is a fixture)

    def test_x(browser, tmp_path):
        with LabelServer(["--review", str(out)]) as server:
            page = new_page(browser, server.url)
"""
from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from facecap_bringup.launch import die_with_parent

#: Debian's chromium (the ``chromium`` package); FACECAP_CHROMIUM overrides.
CHROMIUM = os.environ.get("FACECAP_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
#: Seconds for ``facecap label`` to print its URL (imports, first frame decode).
START_TIMEOUT_S = 30.0
#: Playwright's default wait for a selector or an expectation (ms).
WAIT_MS = 10_000
#: The page is laid out for a laptop screen.
VIEWPORT = {"width": 1400, "height": 860}
URL_LINE = re.compile(r"facecap label: open (http://\S+)")


@pytest.fixture(scope="module")
def browser():
    """A headless chromium (one per test module)."""
    if not Path(CHROMIUM).exists():
        message = f"chromium not found at {CHROMIUM}: run `make chromium` (apt-get install " \
                  f"chromium)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                               args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
        try:
            yield b
        finally:
            b.close()


def new_page(browser, url: str, *, ready: str = "body[data-ready='1']"):
    """A fresh page (own context: no shared storage) at ``url``, once ``ready`` matches; script
    errors are collected in ``page.errors`` (a test asserts it empty), the HTTP errors chromium
    logs in ``page.http_errors``."""
    context = browser.new_context(viewport=VIEWPORT)
    context.set_default_timeout(WAIT_MS)
    page = context.new_page()
    page.errors = []                     # script errors: a test asserts none
    page.http_errors = []                # 4xx/5xx answers chromium logs (some are expected)

    def console(m):
        if m.type == "error":
            (page.http_errors if m.text.startswith("Failed to load resource")
             else page.errors).append(m.text)
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.on("console", console)
    page.goto(url)
    page.wait_for_selector(ready)
    return page


class LabelServer:
    """``facecap label ARGS`` in its own process group on a free port; ``url`` once it printed
    it. Always reaped (SIGINT, then SIGKILL)."""

    def __init__(self, args, cwd=None, env=None):
        self.args = [str(a) for a in args]
        self.cwd = cwd
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.proc: subprocess.Popen | None = None
        self.url = ""
        self.lines: list[str] = []
        self._lines: queue.Queue = queue.Queue()

    def __enter__(self) -> "LabelServer":
        cmd = [sys.executable, "-m", "facecap_bringup.cli", "label", *self.args, "--port", "0"]
        # dies with the test process however that ends (a killed pytest runs no __exit__)
        self.proc = subprocess.Popen(cmd, cwd=self.cwd, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True,
                                     preexec_fn=die_with_parent(os.getpid()))
        threading.Thread(target=self._read, daemon=True).start()
        while True:
            try:
                line = self._lines.get(timeout=START_TIMEOUT_S)
            except queue.Empty:
                self.close()
                raise AssertionError(f"facecap label printed no URL in {START_TIMEOUT_S} s: "
                                     f"{self.output()}") from None
            if line is None:
                self.close()
                raise AssertionError(f"facecap label exited {self.proc.returncode} before "
                                     f"serving: {self.output()}")
            m = URL_LINE.search(line)
            if m:
                self.url = m.group(1)
                return self

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._lines.put(line)
        self.proc.wait()
        self._lines.put(None)

    def output(self) -> str:
        return " | ".join(self.lines[-20:])

    def close(self) -> int | None:
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        return p.returncode

    def __exit__(self, *exc):
        self.close()


def canvas_point(page, x: float, y: float, canvas: str = "#view") -> tuple[float, float]:
    """Page coordinates of image point (x, y) on a label viewer canvas (``window.fcSetup`` or
    ``window.fcReview`` exposes ``viewer``)."""
    return page.evaluate(
        """([sel, x, y]) => {
            const c = document.querySelector(sel);
            const v = (window.fcSetup || window.fcReview).viewer;
            const r = c.getBoundingClientRect();
            const [sx, sy] = v.toScreen(x, y);
            return [r.left + sx, r.top + sy];
        }""", [canvas, x, y])


def canvas_transform(page, canvas: str = "#view"):
    """A function image (x, y) -> page coordinates for the viewer's current zoom and pan (one
    round trip for many clicks; valid until the view is zoomed, panned or resized)."""
    left, top, zoom, px, py = page.evaluate(
        """(sel) => {
            const r = document.querySelector(sel).getBoundingClientRect();
            const v = (window.fcSetup || window.fcReview).viewer;
            return [r.left, r.top, v.zoom, v.pan[0], v.pan[1]];
        }""", canvas)
    return lambda x, y: (left + (x + 0.5) * zoom + px, top + (y + 0.5) * zoom + py)
