"""Screenshot a recording as a person sees it: the official Rerun web viewer in headless Chromium.

The script serves the recording with `rerun --serve-web` (from the `rerun-sdk` wheel), opens the
viewer in Debian's Chromium through Playwright, with WebGL on the SwiftShader software
rasteriser (no GPU and no display needed), moves the time cursor to one view, waits for the
viewer to draw, and saves a PNG. It then checks that the 3D view is not blank: a page that
drew no scene exits with status 1.

Set-up, once (Debian packages and PyPI):

    apt-get install chromium
    pip install rerun-sdk==0.36.3 playwright==1.66.1 pillow

Use:

    python python/tools/screenshot.py recordings/stage2-screened-seed0.rrd --out shot.png

Playwright's own browser download is not needed: the script launches `/usr/bin/chromium`.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

# Chromium's flags for a closed network and no GPU: no background connections, and WebGL on
# SwiftShader (the viewer falls back from WebGPU to WebGL 2 by itself).
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_http(url: str, timeout_s: float) -> None:
    """Waits until `url` answers, or raises TimeoutError."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not answer within {timeout_s:.0f} s") from None
            time.sleep(0.25)


def distinct_colours(png: bytes, box: tuple[int, int, int, int]) -> int:
    """How many distinct colours the screenshot has inside `box` (left, top, right, bottom)."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB").crop(box)
    colours = image.getcolors(maxcolors=1 << 24)
    return len(colours) if colours else 0


@contextlib.contextmanager
def served(recording: Path, rerun: str):
    """Serves `recording` over the web viewer; yields the viewer's URL for it."""
    web_port, grpc_port = free_port(), free_port()
    server = subprocess.Popen(
        [rerun, "--serve-web", "--web-viewer-port", str(web_port), "--port", str(grpc_port), str(recording)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # `rerun` from the wheel is a Python launcher that starts the real binary as its child:
        # a session of their own lets both be stopped together.
        start_new_session=True,
    )
    try:
        viewer = f"http://127.0.0.1:{web_port}/"
        wait_for_http(viewer, timeout_s=30)
        yield viewer, f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)


def screenshot(args: argparse.Namespace) -> bytes:
    """The viewer's page as PNG bytes, once it has stopped changing.

    The viewer takes in a recording a little per frame, and a frame is slow on a software
    rasteriser, so a recording of a few views takes a minute or two to load. The page counts as
    drawn when two screenshots `args.poll_s` apart are the same (the blueprint's time panel
    follows the data, so the last view stays put), or after `args.timeout_s`.
    """
    from playwright.sync_api import sync_playwright

    with served(args.recording, args.rerun) as (viewer, source):
        if args.view is not None:
            source += f"#when=view@{args.view}"
        url = viewer + "?url=" + urllib.parse.quote(source, safe="")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": args.width, "height": args.height})
                page.goto(url)
                page.wait_for_selector("canvas", timeout=60_000)
                deadline = time.monotonic() + args.timeout_s
                shot = page.screenshot(timeout=120_000)
                while time.monotonic() < deadline:
                    time.sleep(args.poll_s)
                    previous, shot = shot, page.screenshot(timeout=120_000)
                    if shot == previous:
                        return shot
                print(f"warning: the page still changed after {args.timeout_s:.0f} s", file=sys.stderr)
                return shot
            finally:
                browser.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", type=Path, help="the .rrd file to open")
    parser.add_argument(
        "--out", type=Path, required=True, help="where to write the picture (.png; .jpg or .webp for smaller files)"
    )
    parser.add_argument(
        "--view",
        type=int,
        default=None,
        help="put the time cursor on this view (the `view` timeline); default: where the viewer opens",
    )
    parser.add_argument("--width", type=int, default=1600, help="page width, pixels")
    parser.add_argument("--height", type=int, default=900, help="page height, pixels")
    parser.add_argument(
        "--poll-s", type=float, default=10.0, help="seconds between the screenshots compared for a settled page"
    )
    parser.add_argument(
        "--timeout-s", type=float, default=300.0, help="longest wait for the page to settle (software WebGL is slow)"
    )
    parser.add_argument("--rerun", default=shutil.which("rerun") or "rerun", help="the rerun CLI (rerun-sdk 0.36.3)")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the Chromium to drive")
    args = parser.parse_args()
    if not args.recording.is_file():
        print(f"error: {args.recording}: no such recording", file=sys.stderr)
        return 2
    png = screenshot(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.out.suffix.lower() == ".png":
        args.out.write_bytes(png)
    else:
        # Another extension (.jpg, .webp) is written in that format: smaller files for docs.
        from PIL import Image

        Image.open(io.BytesIO(png)).convert("RGB").save(args.out, quality=85)
    # The 3D view sits left of centre under the top bar in the default layout; a page whose
    # scene did not draw shows one flat background colour there.
    box = (args.width // 6, args.height // 8, args.width // 2, args.height * 5 // 8)
    colours = distinct_colours(png, box)
    print(f"{args.out}: {args.width}x{args.height}, {colours} distinct colours in the 3D view")
    if colours < 64:
        print(f"error: {args.out}: the 3D view looks blank ({colours} colours)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
