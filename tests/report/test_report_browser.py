"""The report page opened in a real browser (headless Chromium): every image loads, the console
shows no error, and a screenshot is written. Skipped where Chromium is not installed, unless
``YOLOPC_BROWSER_REQUIRED`` is set (``.ci/run`` installs Chromium and sets it)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from oracle_backend import OracleBackend
from yolopc.data.dataset import TeaShootDataset
from yolopc.report.collect import collect_backend
from yolopc.report.page import write_report

BROWSER = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--allow-file-access-from-files", "--virtual-time-budget=10000"]

if BROWSER is None and not os.environ.get("YOLOPC_BROWSER_REQUIRED"):
    pytest.skip("headless Chromium is not installed (Debian: apt install chromium)",
                allow_module_level=True)


def chromium(page: Path, profile: Path, *arguments: str) -> subprocess.CompletedProcess:
    assert BROWSER is not None, "YOLOPC_BROWSER_REQUIRED is set but chromium is not installed"
    return subprocess.run([BROWSER, *FLAGS, f"--user-data-dir={profile}",
                           "--enable-logging=stderr", "--v=0", *arguments, page.as_uri()],
                          capture_output=True, text=True, timeout=120, check=False)


def test_the_page_loads_every_image_without_console_errors(synthetic_dataset, tmp_path):
    split = TeaShootDataset(synthetic_dataset, "train", 128)
    runs = [collect_backend(OracleBackend(split, shift), split, f"oracle {shift}",
                            progress=False) for shift in (0.0, 0.6)]
    page = write_report(runs, tmp_path / "report", "train", str(synthetic_dataset))
    shown = chromium(page, tmp_path / "profile", "--dump-dom")
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert 'data-missing-images="0"' in shown.stdout  # the page's own check ran: none missing
    console = [line for line in shown.stderr.splitlines() if "CONSOLE" in line]
    assert not [line for line in console if "rror" in line], console
    assert "ERR_FILE_NOT_FOUND" not in shown.stderr

    (page.parent / "precision_recall.png").unlink()  # the check sees a missing image
    broken = chromium(page, tmp_path / "profile2", "--dump-dom")
    assert 'data-missing-images="1"' in broken.stdout and "did not load" in broken.stdout

    shot = tmp_path / "report.png"
    taken = chromium(page, tmp_path / "profile3", f"--screenshot={shot}",
                     "--window-size=1400,2400")
    assert taken.returncode == 0 and shot.is_file() and shot.stat().st_size > 10_000
    import cv2

    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (2400, 1400)
    assert np.std(image) > 10  # not a blank page
