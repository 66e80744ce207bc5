"""The model page's photo viewer (issue 34 part 7) in headless Chromium, network off: the camera
after "view from this photo", the photo it shows, a step along an arrow, photos-of of a box
drawn with the mouse against ``sfm.views.photos_of``, a path played against
``sfm.paths.find_path``, the stored annotations; and the data the page is given."""

from __future__ import annotations

import base64
import json
import shutil

import numpy as np
import pytest
from PIL import Image

from index.store import Store
from placemine.explore import data as D
from placemine.explore.browser import Chromium, find_chromium

CHROMIUM = find_chromium()
try:
    import websocket  # noqa: F401
    HAVE_WS = True
except ImportError:
    HAVE_WS = False

needs_browser = [pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)"),
                 pytest.mark.skipif(not HAVE_WS, reason="websocket-client is not installed")]
READY = "window.placemineReady === true && window.placemineViewerReady === true"
MODEL = 1


def browser_test(f):
    for m in needs_browser:
        f = m(f)
    return f


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None or not HAVE_WS:
        pytest.skip("no chromium or websocket-client")
    with Chromium(width=1400, height=1000, timeout_s=120) as b:
        yield b


@pytest.fixture(scope="module")
def model_page(browser, explorer_out):
    """The model page, loaded once (plotly's WebGL under SwiftShader is most of a load's time);
    each test starts by standing at a photo of its choice."""
    out, _ = explorer_out
    page, seconds = browser.open_offline((out / f"model_{MODEL}.html").as_uri(), READY)
    return page


def _clean(page):
    assert page.console_errors() == []
    assert page.network_requests() == []
    assert page.dialogs() == []


def _canvas_rect(page, in_page: bool = True) -> dict:
    """The canvas's box: in the page (a screenshot's clip) or in the viewport (mouse events)."""
    return page.element_rect("pv-canvas", in_page)


def _registered(store: Store, rid: int = MODEL) -> list[int]:
    return [int(r[0]) for r in store.con.execute(
        "SELECT image_id FROM image_poses WHERE reconstruction_id = ? ORDER BY image_id", [rid]).fetchall()]


def _wait_rest(page, image_id: int) -> dict:
    page.wait_for(f"!placemineViewer.state().busy && placemineViewer.state().image_id === {int(image_id)}", 30)
    return page.evaluate("placemineViewer.state()")


def _expected_camera(store: Store, image_id: int, canvas=(960, 600)) -> dict:
    """The photo's camera in the page's 3D frame, from the explorer's own reading of the model
    (ENU when geo-registered), the focal length in the canvas's pixels."""
    view = D.read_model_view(store, MODEL)
    k = int(np.flatnonzero(view.image_ids == image_id)[0])
    enu = D.to_enu(view)
    if enu is not None:
        centre, world_from_cam = enu[1][k], enu[2][k]
    else:
        centre, world_from_cam = view.centres[k], D.quat_to_matrix(view.cam_from_world[k, :4]).T
    photos = D.read_photos(store)
    row = int(np.flatnonzero(photos["image_id"] == image_id)[0])
    w, h = float(photos["width"][row]), float(photos["height"][row])
    f_file = float(view.camera["focal_px"][k]) * w / float(view.camera["width"][k])
    s = min(canvas[0] / w, canvas[1] / h)
    return {"centre": centre, "rotation": world_from_cam.T, "focal_px": f_file * s, "width": w, "height": h,
            "f_file": f_file, "scale": s}


@browser_test
def test_view_from_photo_sets_camera_and_shows_photo(model_page, explorer_out, explore_db, artefacts):
    out, _ = explorer_out
    page = model_page
    with Store(explore_db, read_only=True) as store:
        ids = _registered(store)
        target = ids[-1]
        want = _expected_camera(store, target)
        thumb = D.read_photos(store)
    # select the camera (as a click on it does), then the panel's button
    page.evaluate(f"window.placemineShowCamera({target})")
    page.evaluate("document.querySelector('#camera-panel button.pv-view-from').click()")
    st = _wait_rest(page, target)
    cam = st["camera"]
    np.testing.assert_allclose(cam["centre"], want["centre"], atol=1e-4)
    np.testing.assert_allclose(np.reshape(cam["rotation"], (3, 3)), want["rotation"], atol=1e-5)
    assert cam["focal_px"] == pytest.approx(want["focal_px"], rel=1e-4)
    # the photo's field of view is the view's: its frame fills the canvas's height or width
    fov_photo = 2 * np.degrees(np.arctan(want["height"] / 2 / want["f_file"]))
    assert 2 * np.degrees(np.arctan(want["height"] * want["scale"] / 2 / cam["focal_px"])) == pytest.approx(fov_photo,
                                                                                                         rel=1e-4)
    # the photo shown is the target's thumbnail, drawn in its frame: the canvas shows its pixels
    row = int(np.flatnonzero(thumb["image_id"] == target)[0])
    shown = st["shown"]
    assert len(shown) == 1 and shown[0]["image_id"] == target and shown[0]["loaded"] and shown[0]["alpha"] == 1
    src = out / shown[0]["src"]
    assert src.is_file() and shown[0]["src"].startswith("thumbs/")
    assert f"_{target}.jpg" in shown[0]["src"] and thumb["content_hash"][row][:8] in shown[0]["src"]
    rect = _canvas_rect(page)
    png = page.screenshot(artefacts / "viewer_view_from.png", clip=rect)
    x0, y0, s = shown[0]["rect"]
    w, h = round(want["width"] * s), round(want["height"] * s)
    got = np.asarray(Image.open(png).convert("RGB"), np.float64)[round(y0):round(y0) + h, round(x0):round(x0) + w]
    ref = np.asarray(Image.open(src).convert("RGB").resize((got.shape[1], got.shape[0])), np.float64)
    other = np.asarray(Image.open(next((out / "thumbs").glob(f"*_{ids[0]}.jpg"))).convert("RGB")
                       .resize((got.shape[1], got.shape[0])), np.float64)
    assert np.abs(got - ref).mean() < 12
    assert np.abs(got - other).mean() > 2 * np.abs(got - ref).mean()  # that photo, not another
    # plotly's overview stands there too: its eye is the camera centre in plotly's scene units
    # (each axis's range mapped to [-aspect / 2, aspect / 2])
    page.wait_for("document.getElementById('model3d')._fullLayout.scene.camera.eye.x === "
                  "placemineViewer.state().overview_camera.eye.x", 30)
    scene = page.evaluate("document.getElementById('model3d').layout.scene")
    eye = page.evaluate("document.getElementById('model3d')._fullLayout.scene.camera.eye")
    for k, ax in enumerate("xyz"):
        lo, hi = scene[f"{ax}axis"]["range"]
        assert eye[ax] == pytest.approx(scene["aspectratio"][ax] * (want["centre"][k] - (lo + hi) / 2) / (hi - lo),
                                        abs=1e-6)
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(artefacts / "viewer_overview_at_camera.png")
    _clean(page)


@browser_test
def test_step_along_an_arrow(model_page, explore_db, artefacts):
    from sfm.views import read_related

    page = model_page
    with Store(explore_db, read_only=True) as store:
        ids = _registered(store)
        rel = {i: read_related(store, i) for i in ids}
    start, relation = next((i, r) for i in ids for r in ("right", "left", "up", "down", "closer", "wider")
                           if rel[i][r])
    page.evaluate(f"placemineViewer.viewFrom({start})")
    _wait_rest(page, start)
    before = page.evaluate("placemineViewer.state().camera")
    # the arrow's button names where it goes and is live; a real click on it moves the camera
    page.evaluate("placemineViewer.duration_ms = 6000")   # slow enough to look at mid-way
    b = page.evaluate(f"(() => {{ const b = document.querySelector('#pv-arrows button[data-relation={relation}]');"
                      "b.scrollIntoView({block: 'center'}); const r = b.getBoundingClientRect();"
                      "return {x: r.x + r.width / 2, y: r.y + r.height / 2, disabled: b.disabled}; })()")
    assert not b["disabled"]
    for kind in ("mousePressed", "mouseReleased"):
        page.send("Input.dispatchMouseEvent", type=kind, x=b["x"], y=b["y"], button="left", clickCount=1)
    # mid-way: the camera is between the two and the photos cross-fade (alphas sum to one)
    page.wait_for("placemineViewer.state().busy && placemineViewer.state().shown.length === 2 && "
                  "placemineViewer.state().shown[1].alpha > 0.2", 20, poll_s=0.02)
    mid = page.evaluate("placemineViewer.state()")
    assert sum(s["alpha"] for s in mid["shown"]) == pytest.approx(1.0)
    assert [s["image_id"] for s in mid["shown"]] == [start, rel[start][relation][0]]
    rect = _canvas_rect(page)
    page.screenshot(artefacts / "viewer_transition.png", clip=rect)
    st = _wait_rest(page, rel[start][relation][0])
    assert st["image_id"] == rel[start][relation][0]
    with Store(explore_db, read_only=True) as store:
        want = _expected_camera(store, st["image_id"])
    np.testing.assert_allclose(st["camera"]["centre"], want["centre"], atol=1e-4)
    assert not np.allclose(mid["camera"]["centre"], before["centre"])
    assert not np.allclose(mid["camera"]["centre"], st["camera"]["centre"])
    page.screenshot(artefacts / "viewer_after_step.png", clip=rect)
    _clean(page)


@browser_test
def test_photos_of_a_drawn_box_is_photos_of(model_page, explorer_out, explore_db, artefacts):
    from sfm.views import photos_of

    out, _ = explorer_out
    page = model_page
    with Store(explore_db, read_only=True) as store:
        src = _registered(store)[0]
    page.evaluate(f"placemineViewer.viewFrom({src})")
    st = _wait_rest(page, src)
    rect = _canvas_rect(page, in_page=False)
    x0, y0, s = st["shown"][0]["rect"]
    k = rect["width"] / st["canvas"][0]
    # drag from a quarter to three quarters of the photo's frame
    with Store(explore_db, read_only=True) as store:
        cam = _expected_camera(store, src)
    pw, ph = cam["width"] * s, cam["height"] * s
    a = (rect["x"] + (x0 + 0.2 * pw) * k, rect["y"] + (y0 + 0.2 * ph) * k)
    b = (rect["x"] + (x0 + 0.8 * pw) * k, rect["y"] + (y0 + 0.8 * ph) * k)
    page.send("Input.dispatchMouseEvent", type="mousePressed", x=a[0], y=a[1], button="left", clickCount=1)
    for t in (0.3, 0.7, 1.0):
        page.send("Input.dispatchMouseEvent", type="mouseMoved", x=a[0] + t * (b[0] - a[0]), y=a[1] + t * (b[1] - a[1]),
                  button="left")
    page.send("Input.dispatchMouseEvent", type="mouseReleased", x=b[0], y=b[1], button="left", clickCount=1)
    page.wait_for("document.querySelectorAll('#pv-hits figure').length > 0", 30)
    box = page.evaluate("placemineViewer.state().drawn.box")
    assert box[0] == pytest.approx(0.2 * cam["width"], abs=2) and box[3] == pytest.approx(0.8 * cam["height"], abs=2)
    listed = page.evaluate("Array.from(document.querySelectorAll('#pv-hits figure')).map(f => +f.dataset.imageId)")
    hits = page.evaluate(f"placemineViewer.photosOf({src}, {json.dumps(box)}).then(h => h)", await_promise=True)
    with Store(explore_db, read_only=True) as store:
        want = photos_of(store, src, tuple(box))
    assert want, "the box holds points seen by some photo"
    assert [h["image_id"] for h in hits] == [w["image_id"] for w in want] == listed
    for h, w in zip(hits, want, strict=True):
        assert h["n_points"] == w["n_points"]
        assert h["score"] == pytest.approx(w["score"], abs=2e-6)
        np.testing.assert_allclose(h["box"], w["box"], atol=0.02)
    page.screenshot(artefacts / "viewer_photos_of.png")
    # a listed photo opens at its camera with the box's projection in it
    page.evaluate("document.querySelector('#pv-hits figure:last-child').click()")
    st = _wait_rest(page, listed[-1])
    assert st["highlight"]["image_id"] == listed[-1]
    _clean(page)


@browser_test
def test_path_played(model_page, explore_db, artefacts):
    from sfm.paths import find_path

    page = model_page
    with Store(explore_db, read_only=True) as store:
        ids = _registered(store)
        a, b = ids[0], ids[-1]
        want = find_path(store, a, b)["image_ids"]
    assert page.evaluate(f"placemineViewer.pathTo({a}, {b})") == want
    page.evaluate(f"placemineViewer.viewFrom({a}); document.getElementById('pv-target').value = '{b}';"
                  "placemineViewer.duration_ms = 300")
    page.evaluate("document.getElementById('pv-play-path').click()")
    st = _wait_rest(page, b)
    assert st["played"] == want
    page.screenshot(artefacts / "viewer_path_end.png", clip=_canvas_rect(page))
    _clean(page)


@browser_test
def test_page_dijkstra_is_plan_paths(model_page):
    """On a graph where the cheapest path takes several steps, the page's search finds the one
    ``sfm.paths.plan_path`` finds over ``path_edges``' costs."""
    from sfm.paths import path_edges, plan_path

    page = model_page
    rng = np.random.default_rng(4)
    n = 40
    ang = np.radians(np.linspace(0, 170, n)) + rng.normal(0, 0.01, n)
    axes = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    pa, pb = np.triu_indices(n, 1)
    keep = rng.random(len(pa)) < 0.5
    pa, pb = pa[keep], pb[keep]
    inl = rng.integers(30, 400, len(pa))
    e = path_edges(axes, pa, pb, inl)
    rows, _ = plan_path({"axes": axes, "a": pa, "b": pb, "inliers": inl}, 0, n - 1)
    assert len(rows) >= 4
    g = {"a": e["a"].tolist(), "b": e["b"].tolist(), "cost": e["cost"].tolist()}
    assert page.evaluate(f"placemineViewer.dijkstra({n}, {json.dumps(g)}, 0, {n - 1})") == rows


@pytest.fixture(scope="module")
def annotated(explore_db, tmp_path_factory):
    """A copy of explore_db with a label on the middle of a photo and an orbit of the model's
    photos in a stated order (a 6-photo model holds no orbit the stage would find: the
    player is tested on a stored one), and its explorer."""
    from placemine.explore import build_explorer
    from sfm.annotate import annotate
    from summarize import schema

    work = tmp_path_factory.mktemp("viewer_annotated")
    db = work / "placemine.duckdb"
    shutil.copyfile(explore_db, db)
    with Store(db) as store:
        ids = _registered(store)
        src = ids[1]
        w, h = store.con.execute("SELECT width, height FROM images WHERE image_id = ?", [src]).fetchall()[0]
        res = annotate(store, src, (0.25 * w, 0.25 * h, 0.75 * w, 0.75 * h), "<b>door</b>")
        schema.ensure(store)
        order = ids[::-1]
        with store.transaction():
            store.con.execute("INSERT INTO capture_groups VALUES (90, 'orbit', ?, 0, ?, 50.0, 0, 0, 0, 1.0, NULL)",
                              [MODEL, len(order)])
            for k, i in enumerate(order):
                store.con.execute("INSERT INTO capture_group_members VALUES (90, ?, ?, ?)", [k, i, 10.0 * k])
    with Store(db, read_only=True) as store:
        build_explorer(store, work / "out", popups=False)
    return db, work / "out", src, res, order


@browser_test
def test_annotations_shown(browser, annotated, artefacts):
    from sfm.annotate import transfers

    db, out, src, res, _ = annotated
    page, _ = browser.open_offline((out / f"model_{MODEL}.html").as_uri(), READY)
    with Store(db, read_only=True) as store:
        placed = [t for t in transfers(store) if t["image_id"] is not None]
        ids = set(_registered(store))
    on_model = {t["image_id"]: t for t in placed if t["image_id"] in ids}
    assert src in on_model
    shipped = page.evaluate("JSON.parse(document.getElementById('pm-data').textContent).viewer.annotations")
    assert {int(k) for k in shipped} == set(on_model)
    for k, v in shipped.items():
        assert v[0]["label"] == "<b>door</b>"
        np.testing.assert_allclose(v[0]["box"], on_model[int(k)]["box"])
    page.evaluate(f"placemineViewer.viewFrom({src})")
    _wait_rest(page, src)
    items = page.evaluate("Array.from(document.querySelectorAll('#pv-annotations li')).map(l => l.textContent)")
    assert len(items) == 1 and items[0].startswith("<b>door</b>")   # as text, not markup
    png = page.screenshot(artefacts / "viewer_annotation.png", clip=_canvas_rect(page))
    a = np.asarray(Image.open(png).convert("RGB"), np.int16)
    yellow = ((a[..., 0] > 220) & (a[..., 1] > 190) & (a[..., 2] < 110)).sum()
    assert yellow > 200   # the label's box and tag drawn over the photo
    _clean(page)


def test_views_script_round_trips(explore_db):
    """``model_<id>_views.js`` decodes to the model's cameras, points and observations."""
    from placemine.explore.viewer import views_script
    from sfm.views import read_model_views

    with Store(explore_db, read_only=True) as store:
        mv = read_model_views(store, MODEL)
    text = views_script(mv)
    prefix = f"(window.placemineViews = window.placemineViews || {{}})[{MODEL}] = "
    assert text.startswith(prefix)
    d = json.loads(text[len(prefix):].rstrip().rstrip(";"))
    cams = np.frombuffer(base64.b64decode(d["cams"]), "<f8").reshape(-1, 23)
    np.testing.assert_array_equal(cams[:, 22], mv.cams.image_id)
    np.testing.assert_array_equal(cams[:, 15], mv.cams.focal_px)
    np.testing.assert_array_equal(np.frombuffer(base64.b64decode(d["xyz"]), "<f8").reshape(-1, 3), mv.xyz)
    counts = np.frombuffer(base64.b64decode(d["counts"]), "<" + d["counts_type"])
    rows = np.frombuffer(base64.b64decode(d["rows"]), "<" + d["rows_type"])
    pairs = {(int(p), int(r)) for p, r in zip(np.repeat(np.arange(len(counts)), counts), rows, strict=True)}
    assert pairs == set(zip(mv.obs_point.tolist(), mv.obs_image.tolist(), strict=True))


def test_viewer_payload_frame_and_relations(explore_db):
    """The viewer's cameras are the 3D figure's (ENU when geo-registered), its related views the
    table's, its path graph ``path_edges``'."""
    from placemine.explore.viewer import viewer_payload
    from sfm.paths import read_path_graph
    from sfm.views import read_model_related, read_model_views, read_related

    with Store(explore_db, read_only=True) as store:
        view = D.read_model_view(store, MODEL)
        mv = read_model_views(store, MODEL)
        v = viewer_payload(view, mv, (read_model_related(store, MODEL), read_path_graph(store, MODEL)), [], {})
        rel = {i: read_related(store, i) for i in view.image_ids.tolist()}
        cams = [_expected_camera(store, i) for i in view.image_ids.tolist()]
    assert v["cams"]["image_id"] == view.image_ids.tolist()
    np.testing.assert_allclose(np.reshape(v["cams"]["centre"], (-1, 3)), [c["centre"] for c in cams], atol=1e-5)
    np.testing.assert_allclose(np.reshape(v["cams"]["rotation"], (-1, 3, 3)), [c["rotation"] for c in cams], atol=1e-6)
    for i, r in rel.items():
        assert v["related"].get(str(i), {}) == {k: x for k, x in r.items() if x}
    assert all(d > 0 for d in v["cams"]["depth"])
    g = v["graph"]
    a = np.frombuffer(base64.b64decode(g["a"]), "<" + g["rows_type"])
    cost = np.frombuffer(base64.b64decode(g["cost"]), "<f8")
    assert len(a) == len(cost) == g["n_edges"] > 0


@browser_test
def test_orbit_played(browser, annotated, artefacts):
    """A stored orbit (summarize.readers.read_capture_groups) plays its photos in its order."""
    db, out, _, _, order = annotated
    page, _ = browser.open_offline((out / f"model_{MODEL}.html").as_uri(), READY)
    options = page.evaluate("Array.from(document.querySelectorAll('#pv-orbit option')).map(o => o.textContent)")
    assert len(options) == 1 and options[0].startswith(f"orbit 1 ({len(order)} photos")
    page.evaluate("placemineViewer.duration_ms = 300; document.getElementById('pv-play-orbit').click()")
    _wait_rest(page, order[-1])
    page.wait_for(f"placemineViewer.state().played.length === {len(order)}", 60)
    assert page.evaluate("placemineViewer.state().played") == order
    page.screenshot(artefacts / "viewer_orbit_end.png", clip=_canvas_rect(page))
    _clean(page)
