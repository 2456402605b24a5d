"""Screenshots of three pages of the built site in headless Chromium (the browser check).

Builds nothing: build the site first (README.md, "Build the documentation site")::

    python -m sphinx -W -n --keep-going -b html docs docs/_build/html
    python docs/screenshots.py            # writes docs/_build/screenshots/*.png

Pages: the ``DiffGATConv`` reference (its formula typeset by the local MathJax), the results
page (its figures loading) and the extending guide, opened from the folder (``file://``, no
server, no network). Look at the PNGs: no broken images, equations rendered, no raw reST.
Needs Debian's ``chromium`` (``apt-get install -y chromium``) or ``--browser PATH``.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

DOCS = Path(__file__).resolve().parent
# name -> (page, window height): the results page is taken 6000 px tall, as its summary table
# fills the first 2000 px and the figures follow
PAGES = {
    "diffgatconv": ("reference/nn.html#magicgnn.nn.DiffGATConv", 2000),
    "results": ("results.html", 6000),
    "extending": ("extending.html", 2000),
}
# as root, without the sandbox; no background connections (the machine has no network)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars",
         # time for MathJax to typeset before the picture is taken
         "--virtual-time-budget=10000"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--site", default=str(DOCS / "_build" / "html"), help="the built site")
    parser.add_argument("--out", default=str(DOCS / "_build" / "screenshots"))
    parser.add_argument("--browser", default=shutil.which("chromium") or "chromium")
    args = parser.parse_args(argv)
    site, out = Path(args.site).resolve(), Path(args.out)
    if not (site / "index.html").is_file():
        print(f"no built site at {site}: build it first (python -m sphinx -W -n --keep-going "
              f"-b html docs docs/_build/html)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    broken = [f"{path}: {src}" for path in {p.partition("#")[0] for p, _ in PAGES.values()}
              for src in re.findall(r'<img [^>]*src="([^":]+)"', (site / path).read_text())
              if not (site / path).parent.joinpath(src).is_file()]
    if broken:  # an image the page names that is not in the site
        print("broken images:\n  " + "\n  ".join(broken), file=sys.stderr)
        return 1
    for name, (page, height) in PAGES.items():
        path, _, anchor = page.partition("#")
        url = (site / path).as_uri() + (f"#{anchor}" if anchor else "")
        png = out / f"{name}.png"
        with tempfile.TemporaryDirectory() as profile:
            subprocess.run([args.browser, *FLAGS, f"--window-size=1280,{height}",
                            f"--user-data-dir={profile}",
                            f"--screenshot={png.resolve()}", url],
                           check=True, capture_output=True, timeout=120)
        print(f"{png}  <- {url}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
