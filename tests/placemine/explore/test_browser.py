"""The explorer in a real browser: headless Chromium, network off, pages opened from disk.

Checks what a user would see: no console errors or exceptions, no network request, the map
and the 3D view drawn (non-blank pixels in their screenshots), and clicking a camera shows its
photo and its match-graph neighbours. Screenshots are kept as artefacts (see conftest).
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from index.store import Store
from placemine.explore.browser import Chromium, find_chromium

CHROMIUM = find_chromium()
try:
    import websocket  # noqa: F401
    HAVE_WS = True
except ImportError:
    HAVE_WS = False

pytestmark = [
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)"),
    pytest.mark.skipif(not HAVE_WS, reason="websocket-client is not installed"),
]

READY = "window.placemineReady === true"


@pytest.fixture(scope="module")
def browser():
    with Chromium(width=1400, height=1000, timeout_s=120) as b:
        yield b


def _rect(page, selector: str) -> dict:
    r = page.evaluate(f"(() => {{ const r = document.querySelector({selector!r}).getBoundingClientRect();"
                      "return {x: r.x + window.scrollX, y: r.y + window.scrollY, width: r.width, height: r.height}; })()")
    return {k: float(v) for k, v in r.items()}


def _scroll_to(page, selector: str) -> dict:
    page.evaluate(f"document.querySelector({selector!r}).scrollIntoView({{block: 'start'}})")
    r = page.evaluate(f"(() => {{ const r = document.querySelector({selector!r}).getBoundingClientRect();"
                      "return {x: r.x, y: r.y, width: r.width, height: r.height}; })()")
    return {k: float(v) for k, v in r.items()}


def _drawn_fraction(png) -> tuple[float, int]:
    """Share of pixels that are not the page's plain background, and distinct colours."""
    a = np.asarray(Image.open(png).convert("RGB"), np.int16)
    bg = np.array([255, 255, 255])
    drawn = np.abs(a - bg).sum(-1) > 30
    return float(drawn.mean()), len(np.unique(a.reshape(-1, 3), axis=0))


def _clean(page):
    assert page.console_errors() == []
    assert page.network_requests() == []
    assert page.dialogs() == []


def test_collection_page_map(browser, explorer_out, artefacts):
    out, _ = explorer_out
    page, seconds = browser.open_offline((out / "index.html").as_uri(), READY)
    assert seconds < 60
    _clean(page)
    # plotly drew the Natural Earth layers from the preloaded topojson (none fetched)
    n_land = page.evaluate("document.querySelectorAll('#map .layer.land path, #map .layer.coastlines path').length")
    n_points = page.evaluate("document.querySelectorAll('#map .scattergeo .point').length")
    assert n_land >= 1 and n_points >= 10
    page.screenshot(artefacts / "index.png")
    page.screenshot(artefacts / "index_map.png", clip=_rect(page, "#map"))
    frac, colours = _drawn_fraction(artefacts / "index_map.png")
    assert frac > 0.3 and colours > 20
    # every thumbnail decodes from thumbs/ (lazy ones loaded now)
    page.evaluate("document.querySelectorAll('details').forEach(d => d.open = true);"
                  "Array.from(document.images).forEach(i => { i.loading = 'eager'; })")
    page.wait_for("Array.from(document.images).every(i => i.complete)", 30)
    thumbs = page.evaluate("Array.from(document.images).map(i => [i.getAttribute('src'), i.naturalWidth])")
    assert thumbs and all(src.startswith("thumbs/") and w > 0 for src, w in thumbs)


def test_model_page_3d_and_camera_click(browser, explorer_out, explore_db, artefacts):
    out, _ = explorer_out
    page, seconds = browser.open_offline((out / "model_1.html").as_uri(), READY)
    assert seconds < 60
    _clean(page)
    assert page.evaluate("document.querySelectorAll('#model3d canvas').length") >= 1
    page.screenshot(artefacts / "model_1.png")
    page.screenshot(artefacts / "model_1_3d.png", clip=_rect(page, "#model3d"))
    frac, colours = _drawn_fraction(artefacts / "model_1_3d.png")
    a = np.asarray(Image.open(artefacts / "model_1_3d.png").convert("RGB"), np.int16)
    red = ((a[..., 0] > 180) & (a[..., 1] < 90) & (a[..., 2] < 90)).sum()   # camera frusta
    assert frac > 0.002 and colours > 50 and red > 30

    with Store(explore_db, read_only=True) as store:
        ids = [int(r[0]) for r in store.con.execute(
            "SELECT image_id FROM image_poses WHERE reconstruction_id = 1 ORDER BY image_id").fetchall()]
        target = ids[-1]
        n_nb = store.con.execute("SELECT count(*) FROM matches WHERE verified AND (image_id_a = ? OR image_id_b = ?)",
                                 [target, target]).fetchall()[0][0]
        path = store.con.execute("SELECT path FROM images WHERE image_id = ?", [target]).fetchall()[0][0]
    # a click on a camera marker reaches plotly's click event with the photo id
    page.evaluate("document.getElementById('model3d').emit('plotly_click', "
                  f"{{points: [{{customdata: {target}, data: {{name: 'cameras'}}}}]}})")
    page.wait_for(f"window.placemineSelected == {target}", 10)
    # the panel names the photo by its file, not by the database's id
    assert page.evaluate("document.querySelector('#camera-panel h3').textContent") == path
    page.wait_for("Array.from(document.querySelectorAll('#camera-panel img')).every(i => i.complete)", 10)
    assert page.evaluate("Array.from(document.querySelectorAll('#camera-panel img'))"
                         ".every(i => i.naturalWidth > 0)")
    assert page.evaluate("document.querySelectorAll('#camera-panel .grid figure').length") == min(n_nb, 12)
    # the selected camera is highlighted in the 3D view
    colours = page.evaluate("document.getElementById('model3d').data.find(t => t.name === 'cameras').marker.color")
    assert colours[ids.index(target)] != colours[0]
    # a real mouse click on a photo of the grid selects it too
    first = ids[0]
    r = _scroll_to(page, f"#photos figure[data-image-id='{first}']")
    for kind in ("mousePressed", "mouseReleased"):
        page.send("Input.dispatchMouseEvent", type=kind, x=r["x"] + r["width"] / 2, y=r["y"] + 20,
                  button="left", clickCount=1)
    page.wait_for(f"window.placemineSelected == {first}", 10)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(artefacts / "model_1_selected.png")
    _clean(page)


def test_every_model_page_loads_clean(browser, explorer_out):
    out, summary = explorer_out
    for k in range(1, summary["models"] + 1):
        page, _ = browser.open_offline((out / f"model_{k}.html").as_uri(), READY)
        _clean(page)


def test_popup_pages_draw_the_folded_model(browser, explorer_out, artefacts):
    import re

    out, summary = explorer_out
    popups = sorted(out.glob("popup_*.html"))
    assert len(popups) == summary["popups"] >= 1
    drawn = {}
    for path in popups:
        page, _ = browser.open_offline(path.as_uri(), READY)
        _clean(page)
        n = page.evaluate("document.getElementById('popup3d')._fullData[0].i.length")
        header = (out / "popup" / f"{path.stem}.ply").read_bytes()[:600].decode("ascii", "replace")
        assert n == int(re.search(r"element face (\d+)", header).group(1)) > 0  # every face of the PLY
        drawn[path] = n
    best = max(drawn, key=drawn.get)  # the photo with the most ground and facade in view
    page, _ = browser.open_offline(best.as_uri(), READY)
    r = _scroll_to(page, "#popup3d")
    png = page.screenshot(artefacts / "popup.png", clip=r)
    frac, colours = _drawn_fraction(png)
    assert frac > 0.05 and colours > 200


def test_place_page_plays_its_time_lapse(browser, explorer_out, artefacts):
    """The time-lapse plays: its frames decode from the copied PNGs, play advances them, the
    time axis marks the frame shown, and the slider and the axis jump to a frame."""
    out, summary = explorer_out
    pages = sorted(out.glob("place_*.html"))
    assert pages and summary["timelapse_pages"] == len(pages)
    page, seconds = browser.open_offline(pages[0].as_uri(), READY)
    assert seconds < 60
    _clean(page)
    state = """(() => { const b = document.querySelector('section.timelapse'); const img = b.querySelector('img.tl-frame');
        const gd = b.querySelector('.tl-axis'); return {frame: parseInt(b.dataset.frame, 10), src: img.getAttribute('src'),
        w: img.naturalWidth, complete: img.complete, n: gd.data[0].x.length, marker: gd.data[1].x[0], xs: gd.data[0].x,
        drawn: !!gd.querySelector('.main-svg'), label: b.querySelector('.tl-label').textContent}; })()"""
    page.wait_for("document.querySelector('img.tl-frame').complete && document.querySelector('img.tl-frame').naturalWidth > 0", 20)
    s0 = page.evaluate(state)
    assert s0["frame"] == 0 and s0["w"] > 0 and s0["drawn"] and s0["n"] >= 3
    assert s0["marker"] == s0["xs"][0] and "frame 1 of" in s0["label"]
    page.screenshot(artefacts / "timelapse_place_page.png")
    page.evaluate("document.querySelector('.tl-play').click()")
    page.wait_for("parseInt(document.querySelector('section.timelapse').dataset.frame, 10) >= 2", 20)
    page.evaluate("document.querySelector('.tl-play').click()")  # pause
    s1 = page.evaluate(state)
    assert s1["frame"] >= 2 and s1["src"] != s0["src"] and s1["marker"] == s1["xs"][s1["frame"]]
    page.wait_for("document.querySelector('img.tl-frame').complete && document.querySelector('img.tl-frame').naturalWidth > 0", 20)
    # the slider jumps to the last frame
    page.evaluate("(() => { const s = document.querySelector('.tl-slider'); s.value = s.max;"
                  "s.dispatchEvent(new Event('input')); })()")
    s2 = page.evaluate(state)
    assert s2["frame"] == s2["n"] - 1 and s2["marker"] == s2["xs"][-1]
    page.screenshot(artefacts / "timelapse_place_page_last.png")
    frac, colours = _drawn_fraction(artefacts / "timelapse_place_page_last.png")
    assert frac > 0.1 and colours > 50
    _clean(page)
