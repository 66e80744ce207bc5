"""Browsing real photos (issue 34): the browse commands on Strecha's Herz-Jesus-P8 and
fountain-P11 (halved to 768x512) and on OpenSfM's Lund (29 photos at 768x576), then the
explorer's photo viewer on those models in headless Chromium, with screenshots to look at.

    .venv/bin/python bench/browse_real.py [--work /tmp/browse-real] [--look bench/out/browse_real]
                                          [--out bench/results/browse_real.json] [--no-browser]

Each set is indexed by ``placemine index`` (``--until orbits``; kept in ``--work`` and reused
when there), then, as whole processes: ``annotate`` a door (Herz-Jesus 0003.jpg's right-hand
door; the front of the yellow house round Lund 05.jpg's door), ``annotations``, ``photos-of``
of the same box, ``related`` (every Herz-Jesus and fountain photo checked against Strecha's
true cameras: a ``right`` view has its true centre to the right in the source's true camera
frame), ``path`` and ``orbits``. The labelled photos are drawn with their boxes in a contact
sheet per set (``--look``/<set>_label.png). The viewer (``placemine explore``): view from the
door photo, a step along an arrow (mid-way and after), the door box drawn with the mouse (its
photos-of list and the annotations), a path played, fountain-P11's orbit played; each a
screenshot in ``--look``. Nothing here is scored against a truth beyond the true cameras: the
boxes are looked at (bench/README.md says what was seen).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from measure import loadavg, result_path, run_started, write_report  # noqa: E402

PY = [sys.executable, "-m", "placemine"]
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
HJ, FOUNTAIN = "Herz-Jesus-P8", "fountain-P11"
# boxes in the photo files' pixels (picked by eye on the 768 px files)
SETS = {
    "strecha": {"scenes": {HJ: 0.5, FOUNTAIN: 0.5}, "label_photo": f"{HJ}/0003.jpg", "box": (503, 193, 588, 335),
                "label": "door", "path": (f"{HJ}/0000.jpg", f"{HJ}/0007.jpg")},
    "lund": {"scenes": {"": 0.75}, "label_photo": "05.jpg", "box": (110, 180, 250, 340),
             "label": "yellow house", "path": None},  # None: the model's first and last photos
}


def run(*args: str) -> tuple[object, dict]:
    """``placemine ARGS --json`` as a whole process: (its JSON, wall / CPU seconds and load)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0, t0 = loadavg(), time.perf_counter()
    r = subprocess.run(PY + [*args, "--json"], capture_output=True, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:  # recorded, and the run goes on
        return None, {"error": r.stderr.strip()[-400:], "wall_s": round(time.perf_counter() - t0, 3)}
    return json.loads(r.stdout), {"wall_s": round(time.perf_counter() - t0, 3),
                                  "cpu_s": round(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, 3),
                                  "loadavg_start": load0, "loadavg_end": loadavg()}


def prepare(name: str, work: Path) -> tuple[Path, Path, dict]:
    """The set's photos (resized) and its indexed database in ``work``/<name>."""
    spec = SETS[name]
    photos, db = work / name / "photos", work / name / "pm.duckdb"
    if not photos.exists():
        for scene, scale in spec["scenes"].items():
            src = DATA / ("strecha/" + scene + "/images" if name == "strecha" else "opensfm_lund/images")
            (photos / scene).mkdir(parents=True, exist_ok=True)
            for p in sorted(src.glob("*.jpg")):
                with Image.open(p) as im:
                    # EXIF kept: the photos' focal length (35 mm equivalent, size-independent) and GPS
                    # are what a user's photos carry; without them Lund registers 10 of 29, not 29
                    im.resize((round(im.width * scale), round(im.height * scale)), Image.LANCZOS).save(
                        photos / scene / p.name, quality=92, exif=im.info.get("exif", b""))
    rec: dict = {}
    if not db.exists():
        tmp = db.parent / "building.duckdb"
        tmp.unlink(missing_ok=True)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        load0, t0 = loadavg(), time.perf_counter()
        subprocess.run(PY + ["index", str(photos), "--db", str(tmp), "--until", "orbits"], check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        rec = {"wall_s": round(time.perf_counter() - t0, 1),
               "cpu_s": round(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, 1),
               "loadavg_start": load0, "loadavg_end": loadavg()}
        tmp.rename(db)
    return photos, db, rec


def _model_ends(db: Path, photo: str) -> tuple[str, str]:
    """The first and last registered photos (by name) of the model registering ``photo``."""
    from index.images import image_ids_by_path, read_image_paths
    from index.store import Store

    with Store(db, read_only=True) as store:
        iid = image_ids_by_path(store)[photo]
        ids = [int(i) for i, in store.con.execute(
            "SELECT image_id FROM image_poses WHERE reconstruction_id = (SELECT min(reconstruction_id) FROM "
            "image_poses WHERE image_id = ?)", [iid]).fetchall()]
        names = sorted(read_image_paths(store, ids).values())
    return names[0], names[-1]


def strecha_cameras() -> dict:
    """{photo path: (true centre (3,), cam_from_world rotation (3, 3))} of both Strecha scenes."""
    out = {}
    for scene in (HJ, FOUNTAIN):
        for p in sorted((DATA / "strecha" / scene / "gt_cameras").glob("*.camera")):
            v = np.array(p.read_text().split(), np.float64)
            out[f"{scene}/{p.name.removesuffix('.camera')}"] = (v[21:24], v[12:21].reshape(3, 3).T)
    return out


def label_sheet(photos: Path, shown: list[dict], out: Path, width: int = 384) -> Path:
    """The photos showing the label, its box drawn (yellow) on each, in a grid."""
    tiles = []
    for r in shown:
        with Image.open(photos / r["photo"]) as im:
            im = im.convert("RGB")
            d = ImageDraw.Draw(im)
            d.rectangle(r["box"], outline=(255, 220, 0), width=4)
            d.text((8, 8), f"{r['photo']} ({r['n_points']} points)", fill=(255, 220, 0))
            tiles.append(im.resize((width, round(im.height * width / im.width))))
    cols = 4
    h = max(t.height for t in tiles)
    sheet = Image.new("RGB", (cols * width, -(-len(tiles) // cols) * h), "white")
    for k, t in enumerate(tiles):
        sheet.paste(t, ((k % cols) * width, (k // cols) * h))
    sheet.save(out)
    return out


def commands(name: str, photos: Path, db: Path) -> dict:
    """The browse commands on one indexed set (see the module doc)."""
    spec = SETS[name]
    d = ["--db", str(db)]
    box = ",".join(str(v) for v in spec["box"])
    out: dict = {}
    made, out["annotate_time"] = run("annotate", spec["label_photo"], "--box", box, "--label", spec["label"], *d)
    shown, out["annotations_time"] = run("annotations", *d)
    mine = [r for r in shown or [] if r["label"] == spec["label"] and r["box"] is not None]
    hits, out["photos_of_time"] = run("photos-of", spec["label_photo"], "--box", box, *d)
    rel, out["related_time"] = run("related", spec["label_photo"], *d)
    ends = spec["path"] or _model_ends(db, spec["label_photo"])
    path, out["path_time"] = run("path", *ends, *d)
    groups, out["orbits_time"] = run("orbits", *d)
    out.update({"annotate": made, "label_shown_on": [{k: r[k] for k in ("photo", "box", "n_points")} for r in mine],
                "path_ends": list(ends),
                "photos_of": hits, "related": rel, "path": path,
                "orbits": [{"kind": g["kind"], "photos": g["photos"]} for g in groups or []]})
    if name == "strecha":
        gt = strecha_cameras()
        given = right = 0
        for p, (C, R) in gt.items():
            r, _ = run("related", p, *d)
            for side in ("left", "right") if r else ():
                for other in r[side]:
                    dd = R @ (gt[other][0] - C)
                    given += 1
                    right += bool((dd[0] > 0) == (side == "right"))
        out["related_left_right_vs_true_cameras"] = {"given": given, "right": right,
                                                     "share": round(right / given, 4) if given else None}
    return out


def viewer(name: str, db: Path, look: Path, spec: dict) -> dict:
    """The explorer's viewer on the set's models in headless Chromium: screenshots in ``look``."""
    from index.images import image_ids_by_path
    from index.store import Store
    from placemine.explore import build_explorer
    from placemine.explore.browser import BrowserError, Chromium
    from summarize.readers import read_capture_groups

    site = db.parent / "explore"
    with Store(db, read_only=True) as store:
        build_explorer(store, site, popups=False)
        ids = image_ids_by_path(store)
        src = ids[spec["label_photo"]]
        a, b = (ids[p] for p in (spec["path"] or _model_ends(db, spec["label_photo"])))
        rid = int(store.con.execute("SELECT reconstruction_id FROM image_poses WHERE image_id = ? "
                                    "ORDER BY reconstruction_id LIMIT 1", [src]).fetchall()[0][0])
        orbit = next((g for g in read_capture_groups(store) if g["kind"] == "orbit"), None)
        w, h = store.con.execute("SELECT width, height FROM images WHERE image_id = ?", [src]).fetchall()[0]
    ready = "window.placemineReady === true && window.placemineViewerReady === true"
    shots: dict = {}
    rest = "!placemineViewer.state().busy && placemineViewer.state().image_id === {}"

    def canvas(page, in_page=True):
        return page.element_rect("pv-canvas", in_page)

    with Chromium(width=1400, height=1000, timeout_s=300) as br:
        page, secs = br.open_offline((site / f"model_{rid}.html").as_uri(), ready)
        shots["model_page_ready_s"] = round(secs, 1)
        page.evaluate(f"window.placemineShowCamera({src})")
        page.evaluate("document.querySelector('#camera-panel button.pv-view-from').click()")
        page.wait_for(rest.format(src), 60)
        shots["view_from"] = str(page.screenshot(look / f"{name}_view_from.png", clip=canvas(page)))
        st = page.evaluate("placemineViewer.state()")
        rel = page.evaluate(f"JSON.parse(document.getElementById('pm-data').textContent).viewer.related['{src}'] || {{}}")
        shots["arrows"] = page.evaluate("Array.from(document.querySelectorAll('#pv-arrows button'))"
                                        ".map(b => b.dataset.relation + (b.disabled ? ' (off)' : ''))")
        step = next((r for r in ("right", "left", "closer", "wider", "up", "down") if rel.get(r)), None)
        if step:
            try:
                # slow (20 s): under SwiftShader on a loaded machine a frame can take a second
                page.evaluate("placemineViewer.duration_ms = 20000")
                page.evaluate(f"document.querySelector('#pv-arrows button[data-relation={step}]').click()")
                page.wait_for("placemineViewer.state().busy && placemineViewer.state().shown.length === 2 && "
                              "placemineViewer.state().shown[1].alpha > 0.25", 120, poll_s=0.02)
                shots["step_mid"] = str(page.screenshot(look / f"{name}_step_mid.png", clip=canvas(page)))
                page.wait_for(rest.format(rel[step][0]), 120)
                shots["step_after"] = str(page.screenshot(look / f"{name}_step_after.png", clip=canvas(page)))
                shots["step"] = {"relation": step, "to": rel[step][0]}
            except BrowserError as e:
                shots["step_error"] = str(e)
                page.wait_for("!placemineViewer.state().busy", 120)
        # the label's box drawn with the mouse on the source photo
        page.evaluate(f"placemineViewer.duration_ms = 300; placemineViewer.viewFrom({src})")
        st = page.wait_for(rest.format(src), 60) and page.evaluate("placemineViewer.state()")
        r = canvas(page, in_page=False)
        x0, y0, s = st["shown"][0]["rect"]
        k = r["width"] / st["canvas"][0]
        bx = spec["box"]
        pa = (r["x"] + (x0 + bx[0] * s) * k, r["y"] + (y0 + bx[1] * s) * k)
        pb = (r["x"] + (x0 + bx[2] * s) * k, r["y"] + (y0 + bx[3] * s) * k)
        page.send("Input.dispatchMouseEvent", type="mousePressed", x=pa[0], y=pa[1], button="left", clickCount=1)
        for t in (0.3, 0.7, 1.0):
            page.send("Input.dispatchMouseEvent", type="mouseMoved", x=pa[0] + t * (pb[0] - pa[0]),
                      y=pa[1] + t * (pb[1] - pa[1]), button="left")
        page.send("Input.dispatchMouseEvent", type="mouseReleased", x=pb[0], y=pb[1], button="left", clickCount=1)
        page.wait_for("document.querySelectorAll('#pv-hits figure').length > 0", 120)
        shots["drawn_box"] = page.evaluate("placemineViewer.state().drawn.box")
        shots["photos_of_listed"] = page.evaluate("Array.from(document.querySelectorAll('#pv-hits figure'))"
                                                  ".map(f => +f.dataset.imageId)")
        shots["annotations_listed"] = page.evaluate("Array.from(document.querySelectorAll('#pv-annotations li'))"
                                                    ".map(l => l.textContent)")
        page.evaluate("document.getElementById('pv-canvas').scrollIntoView({block: 'start'})")
        shots["photos_of"] = str(page.screenshot(look / f"{name}_photos_of.png"))
        page.evaluate("document.querySelector('#pv-hits figure:last-child').click()")
        page.wait_for(f"!placemineViewer.state().busy && placemineViewer.state().image_id === "
                      f"{shots['photos_of_listed'][-1]}", 60)
        shots["photos_of_opened"] = str(page.screenshot(look / f"{name}_photos_of_opened.png", clip=canvas(page)))
        # a path played
        page.evaluate(f"placemineViewer.viewFrom({a}); document.getElementById('pv-target').value = '{b}';"
                      "placemineViewer.duration_ms = 600")
        page.wait_for(rest.format(a), 60)
        page.evaluate("document.getElementById('pv-play-path').click()")
        page.wait_for(rest.format(b), 300)
        shots["path_played"] = page.evaluate("placemineViewer.state().played")
        shots["path_end"] = str(page.screenshot(look / f"{name}_path_end.png", clip=canvas(page)))
        shots["console_errors"] = page.console_errors()
        shots["network_requests"] = page.network_requests()
        if orbit is not None:
            try:
                page2, _ = br.open_offline((site / f"model_{orbit['reconstruction_id']}.html").as_uri(), ready)
                page2.evaluate("placemineViewer.duration_ms = 1500; document.getElementById('pv-play-orbit').click()")
                n = len(orbit["image_ids"])
                page2.wait_for(f"placemineViewer.state().played.length >= {n // 2}", 120, poll_s=0.05)
                shots["orbit_mid"] = str(page2.screenshot(look / f"{name}_orbit_mid.png", clip=canvas(page2)))
                page2.wait_for(f"placemineViewer.state().played.length === {n} && !placemineViewer.state().busy", 300)
                shots["orbit_played"] = page2.evaluate("placemineViewer.state().played")
                shots["orbit_end"] = str(page2.screenshot(look / f"{name}_orbit_end.png", clip=canvas(page2)))
                shots["orbit_console_errors"] = page2.console_errors()
            except BrowserError as e:
                shots["orbit_error"] = str(e)
    return shots


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/browse-real"), help="Photos and databases (kept).")
    ap.add_argument("--look", type=Path, default=Path(__file__).resolve().parent / "out" / "browse_real",
                    help="Contact sheets and screenshots.")
    ap.add_argument("--sets", default="strecha,lund")
    ap.add_argument("--no-browser", action="store_true", help="Skip the viewer's screenshots.")
    ap.add_argument("--out", default=str(result_path("browse_real.json")))
    args = ap.parse_args()
    args.look.mkdir(parents=True, exist_ok=True)
    report = {"bench": "browse_real", **run_started(), "sets": {}}
    for name in [s for s in args.sets.split(",") if s]:
        photos, db, indexed = prepare(name, args.work)
        # the label goes on a copy: a rerun starts from the indexed database
        work_db = db.parent / "browse.duckdb"
        work_db.write_bytes(db.read_bytes())
        rec = {"index_time": indexed or "indexed by an earlier run", **commands(name, photos, work_db)}
        rec["label_sheet"] = str(label_sheet(photos, rec["label_shown_on"], args.look / f"{name}_label.png"))
        if not args.no_browser:
            try:
                rec["viewer"] = viewer(name, work_db, args.look, SETS[name])
            except Exception as e:  # noqa: BLE001 - the commands' figures are kept; the failure is recorded
                rec["viewer"] = {"error": f"{type(e).__name__}: {e}"}
        report["sets"][name] = rec
    write_report(report, args.out)


if __name__ == "__main__":
    main()
