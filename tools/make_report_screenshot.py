"""The README's screenshot of a real report, and the size and time of a report of real photos.

Runs ``camnoise estimate --uncertainty`` (``--no-band``: plain estimates) on photos of the
shared data (a Canon S95 JPEG at ISO 3200, a Nam DSLR crop, a SIDD phone capture, a CBSD68
photo; ``--images 10`` adds more S95 and Nam frames), opens the report in headless Chromium
1280 px wide and saves the top of the page as ``docs/report-screenshot.png`` (256 colours).
Prints the report's size, the number of external URLs in it (0: it opens offline) and the
command's wall time.

    python tools/make_report_screenshot.py [--data ../shared/data] [--images 4]
        [--out docs/report-screenshot.png] [--height 1500] [--keep DIR] [--no-band]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # camnoise of this checkout

from lab.files import atomic_path
from lab.protocols import DEFAULT_DATA, REPO

from camnoise import cli

PHOTOS = ("stacks/jpeg_burst_canon_s95_iso3200/IMG_6879.JPG",
          "real_pairs/nam_cbdnet/Nam_patches/01_noise.png",
          "real_pairs/sidd_small_resized/noisy/0118_006_N6_00100_00025_3200_L.png",
          "images/CBSD68/101085.png")
MORE = tuple(f"stacks/jpeg_burst_canon_s95_iso3200/IMG_68{k}.JPG" for k in range(80, 84)) + \
    tuple(f"real_pairs/nam_cbdnet/Nam_patches/0{k}_noise.png" for k in (2, 3))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--images", type=int, default=4, help="photos in the report (4 to 10)")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "report-screenshot.png")
    ap.add_argument("--height", type=int, default=1500, help="screenshot height in pixels")
    ap.add_argument("--keep", type=Path, help="keep the report and its files in this folder")
    ap.add_argument("--no-band", action="store_true",
                    help="plain estimates (default: with the posterior's 90 %% band)")
    a = ap.parse_args(argv)
    chromium = shutil.which("chromium")
    if chromium is None:
        ap.error("needs chromium (Debian package 'chromium')")
    photos = [a.data / p for p in (PHOTOS + MORE)[: max(1, min(a.images, 10))]]
    missing = [str(p) for p in photos if not p.is_file()]
    if missing:
        ap.error(f"shared data not found: {missing[0]} (pass --data)")
    work = a.keep or Path(tempfile.mkdtemp(prefix="camnoise-shot-"))
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the tables it prints are not needed
        code = cli.main(["estimate", *map(str, photos), "--out", str(work), "-q",
                         *([] if a.no_band else ["--uncertainty"])])
    wall = time.perf_counter() - t0
    if code != 0:
        print(f"camnoise estimate exited {code}", file=sys.stderr)
        return 1
    page = next(work.glob("*.report.html"))
    text = page.read_text(encoding="utf-8")
    urls = re.findall(r"\w+://", re.sub(r"data:image/\w+;base64,[A-Za-z0-9+/=]+", "", text))
    print(f"{len(photos)} photos: report {page.stat().st_size / 1e6:.2f} MB, {len(urls)} "
          f"external URLs, camnoise estimate {wall:.1f} s wall")
    shot = work / "shot.png"
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--user-data-dir={work / 'profile'}", f"--window-size=1280,{a.height}",
                    f"--screenshot={shot}", page.as_uri()], capture_output=True, check=True,
                   timeout=120)
    from PIL import Image

    with Image.open(shot) as im, atomic_path(a.out) as tmp:
        im.convert("RGB").quantize(256).save(tmp, format="PNG", optimize=True)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1e3:.0f} kB)")
    if a.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
