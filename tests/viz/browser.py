"""Rerun's web viewer in headless Chromium, for tests/viz/test_viewer.py and for the pictures in the README
and docs (`python -m tests.viz.browser OUT_DIR` writes them from the same recordings and screenshots).

How, and why so (rerun-sdk 0.41):
- the viewer's page and wasm come from `rerun.serve_web_viewer` in a process of its own (started in its own
  session, stopped by its process group), and the `.rrd` from a local HTTP server that sends an
  `Access-Control-Allow-Origin` header; the viewer is handed the file's URL (`?url=`). `rerun FILE
  --serve-web` would keep a core busy for as long as it serves the file;
- the page asks for remote fonts, a release check and telemetry: every request that is not to this machine
  is refused, not waited for;
- Chromium is Debian's (`/usr/bin/chromium`; playwright's own browser download is not used), headless,
  software-rendered, with a fresh profile, driven by playwright from PyPI;
- a `#when=` fragment in the URL does not select a time: the blueprints open at the latest step themselves
  (`play_state="following"`).

`python -m tests.viz.browser OUT_DIR` writes the pictures of the README and docs/ from a longer drive and
training: viewer_live.png (dark theme), viewer_live_light.png, viewer_train.png (the validation sequence).

The viewer draws everything into one canvas. `panes` finds the views in a screenshot by the 1-pixel lines
that egui_tiles draws between tiles, so a test can count the views drawn and check that none is blank.
"""

from __future__ import annotations

import functools
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")
VIEWPORT = {"width": 1600, "height": 1000}  # the viewer's titles must be readable at this size
LOAD_TIMEOUT_S = 240.0  # the first load compiles the viewer's wasm: ~40 s on 2 busy cores
SETTLE_S = 0.5  # between looks after a click
STEADY_GAP_S = 1.0  # between the two screenshots that must be equal
CLICKED_FRACTION = 0.05  # of the page's pixels that change when a tab opens (a hover changes ~0.2%)
TOP_BAR_PX = 40  # the viewer's own top bar, above the viewport
LINE_FRACTION = 0.99  # of a line's pixels in the separator colour, for it to cut


def why_not() -> str | None:
    """Why the browser test cannot run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install 'linetracer[dev]')"
    if not Path(CHROMIUM).is_file():
        return f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run installs it)"
    try:
        import PIL  # noqa: F401
    except ImportError:
        return "Pillow is not installed (pip install 'linetracer[dev]')"
    return None


class _FilesWithCors(SimpleHTTPRequestHandler):
    """Serves a folder to the viewer's page, which lives on another port (another origin)."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args) -> None:  # the test's output stays the test's
        pass


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SCREENSHOT_TIMEOUT_MS = 150_000


def _wait_for_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Rerun web viewer did not listen on port {port} within {timeout_s:.0f} s")
            time.sleep(0.1)


@dataclass
class Browser:
    """A headless Chromium page next to a served web viewer and a served folder of recordings."""

    page: object
    viewer_port: int
    files_port: int
    refused: list[str]

    def theme(self, theme: str) -> None:
        """The viewer follows the system's theme: switch it, "dark" or "light", without reloading."""
        self.page.emulate_media(color_scheme=theme)

    def open(self, rrd: str, theme: str) -> float:
        """Open `rrd` (a path below the served folder) in `theme` ("dark" or "light"); returns the seconds
        until its views drew."""
        t0 = time.monotonic()
        self.theme(theme)
        url = f"http://127.0.0.1:{self.viewer_port}/?url=http://127.0.0.1:{self.files_port}/{rrd}&persist=0"
        self.page.goto(url, wait_until="commit")
        # Drawn: the viewport below the top bar is no longer one colour (the page's background).
        while time.monotonic() - t0 < LOAD_TIMEOUT_S:
            time.sleep(1.0)
            if self.screenshot()[TOP_BAR_PX:].std() > 10:
                return time.monotonic() - t0
        raise RuntimeError(f"{rrd}: the viewer drew nothing within {LOAD_TIMEOUT_S:.0f} s")

    def steady(self, path: Path | None = None, timeout_s: float = 120.0) -> np.ndarray:
        """The page once two screenshots a moment apart are the same (the file read, every view drawn; a
        screenshot of an idle page is cheap, of a busy one seconds), and a PNG of it at `path`."""
        deadline = time.monotonic() + timeout_s
        previous = self.screenshot()
        while True:
            time.sleep(STEADY_GAP_S)
            image = self.screenshot()
            if np.array_equal(image, previous) or time.monotonic() > deadline:
                if path is not None:
                    from PIL import Image

                    Image.fromarray(image).save(path, optimize=True)
                return image
            previous = image

    def screenshot(self, path: Path | None = None) -> np.ndarray:
        """The page as an (H, W, 3) uint8 array (and a PNG at `path`)."""
        from PIL import Image

        # Software WebGL on 2 shared cores can take longer than playwright's 30 s default to render a frame
        # while the rest of the suite runs beside it: a wait bound, not a speed check.
        png = self.page.screenshot(timeout=SCREENSHOT_TIMEOUT_MS)
        if path is not None:
            Path(path).write_bytes(png)
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def click(self, x: float, y: float, tries: int = 5, wait_s: float = 12.0) -> None:
        """Click at (x, y) until the page changes in more than a hover's few pixels (a tab opens): a viewer
        busy drawing sometimes drops a click, and clicking a tab again is harmless."""
        before = self.steady()
        for _ in range(tries):
            self.page.mouse.move(x, y)
            time.sleep(SETTLE_S)
            self.page.mouse.click(x, y)
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline:
                time.sleep(SETTLE_S)
                if (self.screenshot() != before).any(axis=2).mean() > CLICKED_FRACTION:
                    return
        raise RuntimeError(f"{tries} clicks at ({x:.0f}, {y:.0f}) changed nothing")


@contextmanager
def browser(folder: Path) -> Iterator[Browser]:
    """Serve `folder` and the web viewer, and open a headless Chromium page; everything is stopped after."""
    from playwright.sync_api import sync_playwright

    files_port, viewer_port = _free_port(), _free_port()
    files = ThreadingHTTPServer(("127.0.0.1", files_port), functools.partial(_FilesWithCors, directory=str(folder)))
    threading.Thread(target=files.serve_forever, daemon=True).start()
    viewer = subprocess.Popen(
        [sys.executable, "-c", "import sys, time, rerun\n"
         f"rerun.serve_web_viewer(web_port={viewer_port}, open_browser=False)\n"
         "sys.stdin.read()"],  # until this process ends: the pipe closes then
        stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    profile = tempfile.mkdtemp(prefix="linetracer-chromium-")
    try:
        _wait_for_port(viewer_port)
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, args=list(CHROMIUM_FLAGS), viewport=VIEWPORT)
            try:
                refused: list[str] = []
                local = ("http://127.0.0.1:", "ws://127.0.0.1:")

                def route(request_route) -> None:
                    url = request_route.request.url
                    if url.startswith(local):
                        request_route.continue_()
                    else:  # fonts, the release check, telemetry: refused at once, not waited for
                        refused.append(url)
                        request_route.abort()

                context.route("**/*", route)
                yield Browser(context.new_page(), viewer_port, files_port, refused)
            finally:
                context.close()
    finally:
        files.shutdown()
        files.server_close()
        try:
            os.killpg(viewer.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        viewer.wait(timeout=10)
        shutil.rmtree(profile, ignore_errors=True)


# --- finding the views in a screenshot ---------------------------------------------------------------
@dataclass(frozen=True)
class Pane:
    """A rectangle of the viewport between tile separators: x0 <= x < x1, y0 <= y < y1 (pixels)."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0


def separator_colour(image: np.ndarray) -> tuple[int, int, int]:
    """The colour of the lines between tiles: the commonest colour of the pixel columns and rows that are one
    colour from end to end, the panels' background colour (the image's commonest) aside."""
    flat = image.reshape(-1, 3)
    values, counts = np.unique(flat[:: max(len(flat) // 20000, 1)], axis=0, return_counts=True)
    background = tuple(int(v) for v in values[counts.argmax()])
    found: dict[tuple, int] = {}
    for lines in (image.transpose(1, 0, 2), image):  # columns, then rows, each as (line, pixel, 3)
        uniform = (lines == lines[:, :1]).all(axis=(1, 2))
        for colour in lines[uniform, 0]:
            key = tuple(int(v) for v in colour)
            if key != background:
                found[key] = found.get(key, 0) + 1
    if not found:
        raise ValueError("no lines between tiles in the image")
    return max(found, key=found.get)


def panes(image: np.ndarray, colour: tuple[int, int, int], box: Pane, min_px: int = 12) -> list[Pane]:
    """The leaves of the guillotine cut of `box` along full-length lines of `colour` (egui_tiles' layout is
    nested rows and columns, so its separators cut the viewport that way), top-left first."""
    region = image[box.y0:box.y1, box.x0:box.x1]
    on = (region == np.asarray(colour, dtype=image.dtype)).all(axis=2)  # (h, w)
    for axis in (1, 0):  # columns first, then rows
        # A line all of the colour, but for a pixel or two where a neighbour's edge overlaps it.
        full = (on.mean(axis=0) if axis == 1 else on.mean(axis=1)) >= LINE_FRACTION
        cuts = np.flatnonzero(full)
        if not len(cuts):
            continue
        size = box.width if axis == 1 else box.height
        edges, start = [], 0
        for cut in [*cuts.tolist(), size]:
            if cut - start >= min_px:
                edges.append((start, cut))
            start = cut + 1
        if len(edges) == 1 and edges[0] == (0, size):
            continue
        out = []
        for a, b in edges:
            child = (Pane(box.x0 + a, box.y0, box.x0 + b, box.y1) if axis == 1 else
                     Pane(box.x0, box.y0 + a, box.x1, box.y0 + b))
            out += panes(image, colour, child, min_px)
        return out
    return [box]


def viewport(image: np.ndarray, colour: tuple[int, int, int]) -> tuple[Pane | None, Pane]:
    """(the tab bar, if the layout opens with one; the tiles below it): the tiles start at the first row
    below the viewer's top bar that holds the separator colour (a tab bar has none)."""
    height, width = image.shape[:2]
    hits = (image[TOP_BAR_PX:] == np.asarray(colour, dtype=image.dtype)).all(axis=2).any(axis=1)
    top = TOP_BAR_PX + int(np.argmax(hits))
    bar = Pane(0, TOP_BAR_PX, width, top) if top - TOP_BAR_PX >= 12 else None
    return bar, Pane(0, top if bar is not None else TOP_BAR_PX, width, height)


def tab_centres(image: np.ndarray, bar: Pane, gap_px: int = 14) -> list[tuple[float, float]]:
    """The centres of the tab labels in the tab bar `bar`, left to right: runs of columns that differ from
    the bar's background, split where `gap_px` columns in a row do not (a tab's icon and label sit closer)."""
    strip = image[bar.y0:bar.y1, bar.x0:bar.x1].astype(np.int16)
    background = np.median(strip.reshape(-1, 3), axis=0)
    ink = (np.abs(strip - background).max(axis=2) > 40).any(axis=0)  # (w,) columns with something drawn
    centres, start, last = [], None, None
    for x in np.flatnonzero(ink).tolist():
        if start is None:
            start = last = x
        elif x - last > gap_px:
            centres.append((bar.x0 + (start + last) / 2, (bar.y0 + bar.y1) / 2))
            start = last = x
        else:
            last = x
    if start is not None:
        centres.append((bar.x0 + (start + last) / 2, (bar.y0 + bar.y1) / 2))
    return centres


def blank(image: np.ndarray, pane: Pane, title_px: int = 26) -> bool:
    """Whether `pane` shows nothing below its title bar: at most two colours there (a view's background and
    an axis or frame line)."""
    body = image[pane.y0 + title_px:pane.y1, pane.x0:pane.x1].reshape(-1, 3)
    return len(np.unique(body[:: max(len(body) // 50000, 1)], axis=0)) <= 2


def title_room(image: np.ndarray, pane: Pane, icons: int = 3, title_px: int = 24, gap_px: int = 5) -> int:
    """Pixels between the end of `pane`'s title and its `icons` buttons at the right of its title bar. egui
    shortens a title that does not fit with an ellipsis right up to the buttons, so a few pixels mean a
    title cut short."""
    strip = image[pane.y0 + 3:pane.y0 + title_px - 3, pane.x0:pane.x1].astype(np.int16)
    background = np.median(strip.reshape(-1, 3), axis=0)
    ink = np.flatnonzero((np.abs(strip - background).max(axis=2) > 40).any(axis=0))
    runs = np.split(ink, np.flatnonzero(np.diff(ink) > gap_px) + 1) if len(ink) else []
    if len(runs) <= icons:
        return 0
    return int(runs[-icons][0] - runs[-icons - 1][-1])


def recordings(root: Path, live_steps: int = 200, train_steps: int = 20) -> None:
    """root/live/live.rrd (the shipped model on the junction track) and root/train/train.rrd (MT-AFA-PredNet
    briefly trained on a small dataset, with two validation sequences logged)."""
    from collect.config import CollectConfig
    from collect.runner import run as collect
    from live.cli import run as run_live
    from live.config import LiveConfig
    from train.config import TrainConfig
    from train.trainer import run as train

    data = str(root / "data.zarr")
    collect(CollectConfig(out=data, variants="base,junction", episodes=2, steps=max(120, train_steps), workers=0,
                          progress=False))
    train(TrainConfig(data=data, out=root / "train", steps=train_steps, eval_every=max(train_steps // 2, 1),
                      log_every=max(train_steps // 2, 1), threads=1, progress=False))
    run_live(LiveConfig(out=root / "live", track="junction", steps=live_steps, progress=False))


def views(container) -> list:
    """The views of a blueprint container, depth first."""
    import rerun.blueprint as rrb

    if isinstance(container, rrb.View):
        return [container]
    return [v for part in container.contents for v in views(part)]


def _look(page: Browser, path: Path, colour, expected: int, patience_s: float = 60.0) -> tuple[np.ndarray, dict]:
    """The page once its tiles (the time panel's strip aside) are as many panes as `expected` views, none
    blank (or `patience_s` has passed: a view may still wait for its data), and what was found there."""
    deadline = time.monotonic() + patience_s
    while True:
        image = page.steady(path)
        _, box = viewport(image, colour)
        tiles = [p for p in panes(image, colour, box) if p.height > 40]  # the time panel is a thin strip
        empty = [p for p in tiles if blank(image, p)]
        if (len(tiles) == expected and not empty) or time.monotonic() > deadline:
            break
    return image, {"screenshot": str(path), "views": expected, "panes": len(tiles),
                   "blank": [repr(p) for p in empty],
                   "title_room": [title_room(image, p) for p in tiles], "tiles": [repr(p) for p in tiles]}


def check(root: Path) -> dict:
    """Open root/live/live.rrd and root/train/train.rrd (see `recordings`) as the viewer test does and report
    what was seen, per layout and tab, for the test to judge: panes against views, blank panes, each title's
    room, the frame's greys in both themes, and the seconds each step took."""
    from viz.images import FLOOR_GREY, LINE_GREY
    from viz.live_view import live_blueprint
    from viz.training_view import training_blueprint

    found: dict = {"seconds": {}, "tabs": []}
    t0 = time.monotonic()
    with browser(root) as page:
        found["seconds"]["live, first load (the wasm compiles)"] = page.open("live/live.rrd", "dark")
        colour = separator_colour(page.steady()[TOP_BAR_PX:])
        dark, found["live"] = _look(page, root / "live_dark.png", colour, len(views(live_blueprint(3, 3).root_container)))
        found["greys"] = {}
        _, box = viewport(dark, colour)
        first = panes(dark, colour, box)[0]  # the camera frame, top left
        for theme in ("dark", "light"):
            image = dark
            if theme == "light":
                page.theme(theme)
                image = page.steady(root / "live_light.png")
            camera = image[first.y0:first.y1, first.x0:first.x1].reshape(-1, 3)
            panel = np.median(image[TOP_BAR_PX:].reshape(-1, 3), axis=0)
            found["greys"][theme] = {"panel": panel.tolist(), **{str(grey): int((camera == grey).all(axis=1).sum())
                                                                for grey in (FLOOR_GREY, LINE_GREY)}}
        found["seconds"]["live, both themes"] = time.monotonic() - t0
        t1 = time.monotonic()
        page.theme("dark")
        page.open("train/train.rrd", "dark")
        tabs = training_blueprint(3, 3).root_container.contents
        for i, tab in enumerate(tabs):
            if i:
                page.click(*centres[i])
            image, seen = _look(page, root / f"train_tab{i}.png", colour, len(views(tab)))
            found["tabs"].append({"name": tab.name, **seen})
            if not i:
                bar, _ = viewport(image, colour)
                centres = tab_centres(image, bar)
                found["tab_labels"] = len(centres)
                if len(centres) != len(tabs):
                    break
        found["seconds"]["train, every tab"] = time.monotonic() - t1
        found["refused"] = sorted(set(page.refused))
    return found


def main(argv: list[str] | None = None) -> int:
    """`python -m tests.viz.browser OUT_DIR`: the pictures; `--check DIR`: `recordings` and `check` in DIR,
    the findings in DIR/found.json (what the viewer test starts in the background)."""
    import json

    args = list(sys.argv[1:] if argv is None else argv)
    problem = why_not()
    if problem is not None:
        print(f"tests.viz.browser: {problem}", file=sys.stderr)
        return 2
    if args[0] == "--check":
        root = Path(args[1])
        recordings(root)
        (root / "found.json").write_text(json.dumps(check(root), indent=1))
        return 0
    out = Path(args[0])
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="linetracer-pictures-") as tmp:
        root = Path(tmp)
        recordings(root, live_steps=1500, train_steps=300)
        with browser(root) as page:
            page.open("live/live.rrd", "dark")
            page.steady(out / "viewer_live.png")
            page.theme("light")
            page.steady(out / "viewer_live_light.png")
            page.theme("dark")
            page.open("train/train.rrd", "dark")
            image = page.steady()
            bar, _ = viewport(image, separator_colour(image[TOP_BAR_PX:]))
            page.click(*tab_centres(image, bar)[1])  # the validation sequence
            page.steady(out / "viewer_train.png")
    print(f"wrote {out}/viewer_live.png, viewer_live_light.png, viewer_train.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
