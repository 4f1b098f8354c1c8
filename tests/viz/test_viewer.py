"""The Rerun web viewer, in headless Chromium, draws every view of the live and the training layouts: each tab
shows as many panes as its views, none blank, with the titles the layouts give them; the camera frames stand
out from the panels in both themes. The pages and the helpers: tests/viz/browser.py."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb

from tests.viz import browser as web

# Pixels between a view's title and its buttons: egui's ellipsis leaves 6 (measured on the live layout's
# camera titles cut to "Frame ?" at 1600 x 1000); a title that fits, tens.
TITLE_ROOM_PX = 12

reason = web.why_not()
pytestmark = pytest.mark.skipif(reason is not None, reason=reason or "")


def views(container) -> list:
    """The views of a blueprint container, depth first."""
    if isinstance(container, rrb.View):
        return [container]
    return [v for part in container.contents for v in views(part)]


def _check_panes(page: web.Browser, path: Path, colour, expected: int, what: str,
                 patience_s: float = 60.0) -> tuple[np.ndarray, list[web.Pane]]:
    """The page once its tiles (the time panel's strip at the bottom aside) are as many panes as the views,
    none blank; a view still waiting for its data is looked at again, for up to `patience_s`."""
    deadline = time.monotonic() + patience_s
    while True:
        image = page.steady(path)
        _, box = web.viewport(image, colour)
        tiles = [p for p in web.panes(image, colour, box) if p.height > 40]  # the time panel is a thin strip
        empty = [p for p in tiles if web.blank(image, p)]
        if (len(tiles) == expected and not empty) or time.monotonic() > deadline:
            break
    assert len(tiles) == expected, f"{what}: {len(tiles)} panes drawn for {expected} views: {tiles} ({path})"
    assert not empty, f"{what}: blank panes {empty} ({path})"
    cut = [p for p in tiles if web.title_room(image, p) < TITLE_ROOM_PX]
    assert not cut, f"{what}: titles cut short (an ellipsis against the buttons) in {cut} ({path})"
    return image, tiles


def test_every_view_of_the_live_and_training_layouts_draws(tmp_path):
    from viz.images import FLOOR_GREY, LINE_GREY
    from viz.live_view import live_blueprint
    from viz.training_view import training_blueprint

    web.recordings(tmp_path)
    timings = {}
    with web.browser(tmp_path) as page:
        timings["live, first load (the wasm compiles)"] = page.open("live/live.rrd", "dark")
        dark = page.steady()
        colour = web.separator_colour(dark[web.TOP_BAR_PX:])
        live_views = views(live_blueprint(3, 3).root_container)
        dark, tiles = _check_panes(page, tmp_path / "live_dark.png", colour, len(live_views), "live.rrd")
        # The camera's four images: the frame's floor and line greys are drawn, and neither is the panel's.
        camera = dark[tiles[0].y0:tiles[0].y1, tiles[0].x0:tiles[0].x1].reshape(-1, 3)
        for theme, image in (("dark", dark), ("light", None)):
            if image is None:
                page.theme(theme)
                image = page.steady(tmp_path / f"live_{theme}.png")
                camera = image[tiles[0].y0:tiles[0].y1, tiles[0].x0:tiles[0].x1].reshape(-1, 3)
            panel = np.median(image[web.TOP_BAR_PX:].reshape(-1, 3), axis=0)
            for grey in (FLOOR_GREY, LINE_GREY):
                assert (camera == grey).all(axis=1).sum() > 500, f"{theme}: grey {grey} missing from the frame"
                assert np.abs(panel - grey).max() >= 25, f"{theme}: the panel is grey {panel}, like the frame's"

        t0 = time.monotonic()
        page.theme("dark")
        page.open("train/train.rrd", "dark")
        tabs = training_blueprint(3, 3).root_container.contents
        for i, tab in enumerate(tabs):
            if i:
                page.click(*centres[i])
            image, _ = _check_panes(page, tmp_path / f"train_tab{i}.png", colour, len(views(tab)),
                                    f"train.rrd tab {tab.name!r}")
            if not i:
                timings["train, second load"] = time.monotonic() - t0
                bar, _ = web.viewport(image, colour)
                centres = web.tab_centres(image, bar)
                assert len(centres) == len(tabs), f"{len(centres)} tab labels drawn for {len(tabs)} tabs"
        # Nothing waited on the outside world: the page's remote requests were refused at once.
        assert all(not url.startswith("http://127.0.0.1") for url in page.refused)
    print(" ".join(f"{what}: {seconds:.0f} s;" for what, seconds in timings.items()))
