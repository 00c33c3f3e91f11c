"""A real browser for the tests and tools: Debian's chromium through its chromedriver, headless, as root."""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

# chromium as root: no sandbox; no GPU, no background traffic, no first-run prompts; a fresh profile each time
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run")


def chromium(tmp: Path, *extra: str) -> webdriver.Chrome:
    o = webdriver.ChromeOptions()
    o.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for a in (*FLAGS, *extra, f"--user-data-dir={tempfile.mkdtemp(dir=tmp, prefix='chromium-')}"):
        o.add_argument(a)
    return webdriver.Chrome(options=o, service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"))
