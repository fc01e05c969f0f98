"""A headless Chromium for the faceplate's tests and benchmark: Debian's ``chromium`` driven
through its ``chromedriver`` by selenium (nothing downloaded; ``.ci/browser-packages.sh``
installs both). Not used by the runtime itself."""

from __future__ import annotations

import shutil

__all__ = ["chromium", "find_chromium"]

FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--no-first-run", "--disable-background-networking", "--disable-extensions",
         "--disable-component-update", "--disable-sync", "--metrics-recording-only",
         "--disable-background-timer-throttling", "--disable-renderer-backgrounding")


def find_chromium() -> tuple[str | None, str | None]:
    """``(browser, driver)`` paths, ``None`` for what is missing."""
    return (shutil.which("chromium") or shutil.which("chromium-browser"),
            shutil.which("chromedriver"))


def chromium(browser: str, driver: str, width: int = 1280, height: int = 900):
    """A selenium WebDriver of a new headless Chromium (``browser``, ``driver``: paths)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for a in (*FLAGS, f"--window-size={width},{height}"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(driver), options=opts)
