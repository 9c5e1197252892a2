"""The demo as a user sees it: every report opens in headless Chromium without errors."""
from __future__ import annotations

import html.parser
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class _Links(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.links = [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        if tag == "a" and a.get("href") and not a["href"].startswith(("http:", "https:", "#")):
            self.links.append(a["href"])


def _open_in_chromium(page: Path, shot: Path, tmp: Path) -> str:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp / 'chromium-profile'}", "--enable-logging=stderr", "--v=0",
           "--window-size=1280,2400", "--virtual-time-budget=5000", f"--screenshot={shot}", page.as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.is_file(), r.stderr[-2000:]
    return r.stderr


@pytest.fixture(scope="module")
def demo(repo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    r = subprocess.run([sys.executable, str(repo_root / "pipelines" / "demo.py"), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "[4/4]" in r.stdout and "demo done" in r.stdout    # progress was shown
    return out


@pytest.mark.slow
def test_demo_reports_exist_and_link_only_existing_files(demo, repo_root):
    index = demo / "index.html"
    p = _Links()
    p.feed(index.read_text())
    pages = [demo / h for h in p.links]
    assert {h for h in p.links} >= {"stereo/report.html", "reconstruct/report.html", "animate/report.html",
                                     "smooth/report.html"}
    for page in [index, *pages]:
        q = _Links()
        q.feed(page.read_text())
        assert q.images, page
        for src in q.images:
            assert (page.parent / src).is_file(), f"{page}: image {src} is missing"
        assert "cdn" not in page.read_text().lower() and "https://" not in page.read_text()
    assert (demo / "animate" / "avatar.glb").stat().st_size > 10_000
    # no path of this machine in any page, and no absolute path in any JSON the demo wrote
    for page in demo.rglob("*.html"):
        text = page.read_text()
        for machine in (str(demo), str(repo_root), str(repo_root.resolve())):
            assert machine not in text, f"{page.relative_to(demo)} holds {machine}"

    def strings(x):
        if isinstance(x, dict):
            for k, v in x.items():
                yield k
                yield from strings(v)
        elif isinstance(x, list):
            for v in x:
                yield from strings(v)
        elif isinstance(x, str):
            yield x

    for doc in demo.rglob("*.json"):
        absolute = [t for t in strings(json.loads(doc.read_text())) if re.search(r"(?:^|[\s(=:'\"])/[A-Za-z]", t)]
        assert not absolute, f"{doc.relative_to(demo)}: {absolute[:3]}"


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian package 'chromium' is not installed")
def test_demo_pages_render_in_chromium_without_errors(demo, tmp_path):
    import cv2

    pages = [demo / "index.html", *sorted(demo.glob("*/report.html"))]
    viewers = 0
    for i, page in enumerate(pages):
        shot = tmp_path / f"shot_{i}.png"
        log = _open_in_chromium(page, shot, tmp_path)
        console = re.findall(r'CONSOLE[^\]]*\] "(.*?)", source', log)
        errors = [c for c in console if "Uncaught" in c or "Error" in c]
        assert not errors, f"{page}: JavaScript errors {errors}"
        for m in re.finditer(r"workbench-viewer: (\d+) triangles, (\d+) px painted", log):
            viewers += 1
            assert int(m.group(1)) > 100 and int(m.group(2)) > 5000, f"{page}: empty 3-D view ({m.group(0)})"
        img = cv2.imread(str(shot))
        assert img is not None and img.std() > 10, f"{page}: blank screenshot"
    assert viewers >= 2          # reconstruct and animate pages each carry one
