"""The screenshot of the live view in docs/: `up --sim` with a few robots, a headless chromium on the page.

    .venv/bin/python tools/view_screenshot.py [--robots 6] [--out docs/view.png] [--wait 20]
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from swarmlight.procs import free_port  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robots", type=int, default=6)
    p.add_argument("--out", default=str(ROOT / "docs" / "view.png"))
    p.add_argument("--wait", type=float, default=20.0, help="wall seconds after every robot is in the table")
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="view-shot-"))
    port = free_port()
    up = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(a.robots), "--no-record",
                           "--view-port", str(port), "--logs", str(tmp / "logs")], cwd=ROOT,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        from selenium.webdriver.common.by import By

        from browser import chromium
        deadline = time.monotonic() + 180
        while True:
            try:
                rows = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/api/robots", timeout=5).read())
                if len(rows) == a.robots:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline and up.poll() is None, "up did not come up"
            time.sleep(1)
        d = chromium(tmp, "--window-size=1060,1000", "--hide-scrollbars")
        try:
            d.get(f"http://127.0.0.1:{port}/")
            time.sleep(3)
            d.find_element(By.CSS_SELECTOR, "#robots tbody tr[data-id='1']").click()
            d.find_element(By.ID, "send").click()              # robot 1: 3 3 300 ms, the form's default
            time.sleep(a.wait)
            d.save_screenshot(a.out)
        finally:
            d.quit()
        # the window is taller than the page (1000 px) so nothing is cut: crop it to the page, without the blank below
        import cv2
        img = cv2.imread(a.out)
        cv2.imwrite(a.out, img[:745], [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"screenshot -> {a.out}")
    finally:
        up.terminate()
        up.wait(60)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
