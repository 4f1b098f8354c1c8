"""The Rerun web viewer, in headless Chromium, draws every view of the live and the training layouts: each tab
shows as many panes as its views, none blank, no title cut short; the camera frames stand out from the panels
in both themes; every request to the outside world is refused. The browser's work runs beside the rest of the
suite (tests/viz/conftest.py); `tests.viz.browser.check` says what it looks at and how."""

from __future__ import annotations

import json

import pytest

from tests.viz import browser as web

# Pixels between a view's title and its buttons: egui's ellipsis leaves 6 (measured on the live layout's
# camera titles cut to "Frame ?" at 1600 x 1000); a title that fits, tens.
TITLE_ROOM_PX = 12
# Of a frame's floor and line greys, at least this many pixels in the camera view of each theme.
GREY_PIXELS = 500

reason = web.why_not()
pytestmark = pytest.mark.skipif(reason is not None, reason=reason or "")


def _judge(seen: dict, what: str) -> None:
    assert seen["panes"] == seen["views"], f"{what}: {seen['panes']} panes drawn for {seen['views']} views ({seen})"
    assert not seen["blank"], f"{what}: blank panes {seen['blank']} ({seen['screenshot']})"
    cut = [tile for tile, room in zip(seen["tiles"], seen["title_room"]) if room < TITLE_ROOM_PX]
    assert not cut, f"{what}: titles cut short (an ellipsis against the buttons) in {cut} ({seen['screenshot']})"


def test_every_view_of_the_live_and_training_layouts_draws(viewer_check):
    from viz.images import FLOOR_GREY, LINE_GREY
    from viz.training_view import training_blueprint

    found = json.loads((viewer_check / "found.json").read_text())
    _judge(found["live"], "live.rrd")
    for theme, greys in found["greys"].items():
        for grey in (FLOOR_GREY, LINE_GREY):
            assert greys[str(grey)] > GREY_PIXELS, f"{theme} theme: the frame's grey {grey} is not drawn"
            assert max(abs(v - grey) for v in greys["panel"]) >= 25, f"{theme}: the panel is as grey as the frame"
    assert {t for t in found["greys"]} == {"dark", "light"}
    tabs = found["tabs"]
    expected = len(training_blueprint(3, 3).root_container.contents)
    assert found["tab_labels"] == len(tabs) == expected, f"{found['tab_labels']} tab labels drawn for {expected} tabs"
    for tab in tabs:
        _judge(tab, f"train.rrd tab {tab['name']!r}")
    assert all(not url.startswith("http://127.0.0.1") for url in found["refused"])
    print(" ".join(f"{what}: {seconds:.0f} s;" for what, seconds in found["seconds"].items()))
