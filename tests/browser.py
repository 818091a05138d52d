"""Open an HTML file in headless Chromium and collect what a user's browser would show.

Drives Chromium through the DevTools protocol (websocket-client); no
browser download, the system's ``chromium`` is used.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageReport:
    console_errors: list[str] = field(default_factory=list)
    images: list[dict[str, Any]] = field(default_factory=list)
    title: str = ""
    screenshot: Path | None = None


def open_in_chromium(html_path: Path, *, work_dir: Path, timeout: float = 60.0) -> PageReport:
    """Load *html_path* headless, return console errors, image decode sizes and a screenshot."""
    import websocket  # websocket-client

    exe = find_chromium()
    if exe is None:
        pytest.skip("no chromium on PATH (.ci/run installs Debian's chromium)")
    profile = work_dir / "chromium-profile"
    profile.mkdir(parents=True, exist_ok=True)
    cmd = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
        f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        ws_url = _devtools_url(proc, timeout)
        browser = websocket.create_connection(ws_url, timeout=timeout)
        ids = iter(range(1, 10**6))

        def call(sock: Any, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
            msg_id = next(ids)
            msg: dict[str, Any] = {"id": msg_id, "method": method, "params": params}
            if session:
                msg["sessionId"] = session
            sock.send(json.dumps(msg))
            while True:
                reply = json.loads(sock.recv())
                if reply.get("method"):
                    events.append(reply)
                if reply.get("id") == msg_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})

        events: list[dict[str, Any]] = []
        target = call(browser, "Target.createTarget", url="about:blank")["targetId"]
        session = call(browser, "Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page.enable", "Runtime.enable", "Log.enable"):
            call(browser, domain, session)
        call(browser, "Page.navigate", session, url=html_path.resolve().as_uri())
        deadline = time.monotonic() + timeout
        while not any(e.get("method") == "Page.loadEventFired" for e in events):
            if time.monotonic() > deadline:
                raise TimeoutError("report did not finish loading")
            events.append(json.loads(browser.recv()))
        js = (
            "JSON.stringify({title: document.title, images: Array.from(document.images).map(i => "
            "({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight, alt: i.alt}))})"
        )
        result = call(browser, "Runtime.evaluate", session, expression=js, returnByValue=True)
        page = json.loads(result["result"]["value"])
        shot = call(browser, "Page.captureScreenshot", session, format="png", captureBeyondViewport=True)
        shot_path = work_dir / "report.png"
        shot_path.write_bytes(base64.b64decode(shot["data"]))
        errors = []
        for e in events:
            if e.get("method") == "Runtime.exceptionThrown":
                errors.append(str(e["params"]["exceptionDetails"].get("text")))
            elif e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") in ("error", "assert"):
                errors.append(" ".join(str(a.get("value", a.get("description"))) for a in e["params"].get("args", [])))
            elif e.get("method") == "Log.entryAdded" and e["params"]["entry"].get("level") == "error":
                errors.append(str(e["params"]["entry"].get("text")))
        browser.close()
        return PageReport(console_errors=errors, images=page["images"], title=page["title"], screenshot=shot_path)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()


def _devtools_url(proc: subprocess.Popen[str], timeout: float) -> str:
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout
    pattern = re.compile(r"DevTools listening on (ws://\S+)")
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                raise RuntimeError(f"chromium exited with code {proc.returncode} before DevTools started")
            continue
        m = pattern.search(line)
        if m:
            # Keep draining stderr so chromium never blocks on a full pipe.
            threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()  # type: ignore[union-attr]
            return m.group(1)
    raise TimeoutError("chromium's DevTools endpoint did not appear")
