"""Screenshots of the documentation site in a headless Chromium, to look at what we built.

    python -m mkdocs build --strict -d site
    python benchmarks/site_screenshots.py --site site --out build/screenshots

writes one PNG per page of :data:`PAGES` (the landing page, the API pages, a gallery page,
the network and command-line pages) and prints their paths. Chromium is run on the local
files only (no server, no network), one page at a time, each bounded in time. Install it
with ``apt-get install chromium``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

#: The pages to look at: (name of the PNG, page of the site, window height in pixels).
PAGES = (
    ("home", "index.html", 1100),
    ("api-index", "api/index.html", 1100),
    ("api-sim", "api/sim/index.html", 1600),
    ("api-analysis", "api/analysis/index.html", 1600),
    ("gallery-offset", "generated/gallery/plot_offset/index.html", 1600),
    ("network", "network/index.html", 1600),
    ("cli", "cli/index.html", 1600),
    ("scenario", "scenario/index.html", 1600),
)

#: Seconds one screenshot may take before it is abandoned.
TIMEOUT = 60.0


def chromium() -> str | None:
    """The Chromium on the PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def screenshot(browser: str, page: Path, png: Path, width: int = 1300, height: int = 1400) -> Path:
    """One headless screenshot of a local page into ``png``; a RuntimeError says why none
    was written."""
    with tempfile.TemporaryDirectory(prefix="cpsmc-chromium-") as profile:  # no state kept
        done = subprocess.run(
            [
                browser,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                f"--user-data-dir={profile}",
                f"--screenshot={png}",
                f"--window-size={width},{height}",
                page.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
    if not png.is_file() or png.stat().st_size == 0:
        raise RuntimeError(f"{page}: no screenshot (exit {done.returncode}): {done.stderr[-500:]}")
    return png


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--site", required=True, help="the built site (mkdocs build -d SITE)")
    parser.add_argument("--out", default="build/screenshots", help="folder of the PNGs")
    parser.add_argument("--only", nargs="*", help="names of PAGES to take (default: all)")
    args = parser.parse_args(argv)
    site, out = Path(args.site), Path(args.out)
    browser = chromium()
    if browser is None:
        print("site_screenshots: no Chromium on the PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    pages = [p for p in PAGES if not args.only or p[0] in args.only]
    missing = [str(site / page) for _, page, _ in pages if not (site / page).is_file()]
    if missing:
        print(f"site_screenshots: not in the built site: {', '.join(missing)}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    for name, page, height in pages:
        print(screenshot(browser, site / page, out / f"{name}.png", height=height))
    return 0


if __name__ == "__main__":
    sys.exit(main())
