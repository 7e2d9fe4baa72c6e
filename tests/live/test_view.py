"""--view in a real headless browser (Debian's chromium): the curve is drawn, the counters advance.

Skipped with a reason when chromium is absent and CI is not set; with CI set a missing chromium
fails (.ci/run installs it).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import threading
import time
import urllib.request

import numpy as np
import pytest
from support.takes import DATA

from phshape.live import run_live
from phshape.live.replay import ReplaySource
from phshape.live.view import LiveView
from phshape.pipeline.common import load_config_for

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    if os.environ.get("CI"):
        raise RuntimeError("CI is set but chromium is not installed (apt-get install -y chromium)")
    pytestmark = pytest.mark.skip(reason="chromium is not installed (apt-get install -y chromium); "
                                         "the live view's browser test needs it")


def _chromium(*args, timeout=60) -> str:
    r = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                        "--no-first-run", "--user-data-dir=" + args[0], *args[1:]],
                       capture_output=True, text=True, timeout=timeout)
    return r.stdout + "\n<!-- stderr: " + r.stderr[-600:] + " -->"


def _counter(dom: str, name: str) -> int:
    m = re.search(rf'id="{name}">(\d+)<', dom)
    assert m, f"no numeric #{name} in the page: {dom[-900:]}"
    return int(m.group(1))


@pytest.mark.slow
def test_view_draws_the_backbone_and_updates(tmp_path):
    cfg = load_config_for(None, DATA / "cbha_trajectory" / "take.csv")
    src = ReplaySource(DATA / "cbha_trajectory" / "take.csv", cfg, 0.02)    # 125 s of frames (stopped at the end)
    view = LiveView(0)
    done: dict = {}
    th = threading.Thread(target=lambda: done.update(run_live(src, cfg, view=view,
                                                             duration_s=150)), daemon=True)
    th.start()
    try:
        t_end = time.monotonic() + 30
        while view._latest is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert view._latest is not None, "no frame reached the view"
        page = urllib.request.urlopen(view.url, timeout=10).read().decode()
        assert "<script" in page and "http" not in page.split("<script", 1)[1]   # no CDN
        # virtual time stands still while a request is open: event streams of 0.5 s (the page
        # reconnects) let the budget run out
        url = view.url + "?s=0.5"
        profile = str(tmp_path / "profile")
        dom1 = _chromium(profile, "--virtual-time-budget=1500", "--dump-dom", url)
        shot = tmp_path / "view.png"
        _chromium(profile, "--window-size=800,600", "--virtual-time-budget=1500",
                  f"--screenshot={shot}", url)
        dom2 = _chromium(profile, "--virtual-time-budget=1500", "--dump-dom", url)
    finally:
        src.stop()
        th.join(timeout=30)
    assert _counter(dom1, "updates") >= 10 and _counter(dom2, "updates") >= 10
    assert _counter(dom2, "frame") > _counter(dom1, "frame")
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[:, :, :3]
    blue = np.all(np.abs(img - np.array([0x1F, 0x5F, 0xBF]) / 255) < 0.08, axis=2)
    assert blue.sum() > 300, "the backbone (blue) is not drawn"
    assert done.get("frames_out", 0) > 0
