"""Real distractors: the 226 labelled photos of ../shared/data together with the 2,997 Im2GPS3k
Flickr photos, indexed end to end by ``placemine index`` as a user would run it.

Im2GPS3k is the world's photos: indoor shots, portraits, streets from 115 countries, a few
landmarks photographed by several authors. Mixed into the labelled collection they are the
distractors a real photo folder has. Printed: wall time, each stage's time, the largest
process's peak RSS, the models found, the registered photos of each labelled place, and
whether any model mixes places:

* a model **mixes places** when it holds photos of two labelled places, a labelled photo and
  an Im2GPS3k photo, or Im2GPS3k photos more than ``--mix-km`` apart (their GPS is the
  authors' geotag, so one landmark's photos sit within a few km);
* the labelled places' figures sit beside those of the labelled photos indexed alone
  (``--alone-json``, an earlier ``bench/sfm_mixed.py`` run): cached, other run, no ratio.

Im2GPS3k photos get their GPS from its ``gps.csv`` (``--gps-csv``), as Flickr metadata would.
``--keep DIR`` keeps the photo links and the database (``bench/geoloc_real.py --indexed-db``
reads it: its instance level is this index's verified photos).

    .venv/bin/python bench/distractors.py [--keep DIR] [--workers N] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import DATA, NOT_PLACES  # noqa: E402
from bench.measure import result_path, run_finished, run_started, timed  # noqa: E402
from geoloc.geo import haversine_km  # noqa: E402

IM2GPS = DATA / "geo" / "im2gps3k"


def link_collection(folder: Path) -> tuple[dict[str, str], dict[str, tuple[float, float]]]:
    """Link the labelled photos under ``mixed/`` and Im2GPS3k under ``im2gps3k/``; write gps.csv.

    Returns ``images.path -> place_label`` (labelled photos) and ``images.path -> (lat, lon)``
    (Im2GPS3k).
    """
    label_of, gps_of = {}, {}
    for r in csv.DictReader(open(DATA / "INDEX.csv")):
        rel = f"mixed/{r['relpath']}"
        label_of[rel] = r["place_label"]
        _link(DATA / r["relpath"], folder / rel)
    for r in csv.DictReader(open(IM2GPS / "gps.csv")):
        rel = f"im2gps3k/{Path(r['file']).name}"
        gps_of[rel] = (float(r["lat_deg"]), float(r["lon_deg"]))
        _link(IM2GPS / r["file"], folder / rel)
    with open(folder.parent / "gps.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "lat_deg", "lon_deg"])
        for p, (la, lo) in gps_of.items():
            w.writerow([p, la, lo])
    return label_of, gps_of


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not dst.is_symlink():
        os.symlink(src, dst)


def model_report(models: list[dict], label_of: dict, gps_of: dict, mix_km: float) -> dict:
    """Which models mix places, and the labelled places' registered photos (pure).

    Parameters
    ----------
    models : [{'names': [images.path, ...]}] one per model
    label_of : images.path -> place_label (labelled photos)
    gps_of : images.path -> (lat_deg, lon_deg) (Im2GPS3k photos)
    mix_km : Im2GPS3k photos farther apart than this in one model mix places
    """
    out, counts = [], Counter(v for v in label_of.values())
    for m in models:
        labels = Counter(label_of[n] for n in m["names"] if n in label_of)
        geo = np.array([gps_of[n] for n in m["names"] if n in gps_of], np.float64).reshape(-1, 2)
        spread = 0.0
        if len(geo) > 1:
            d = haversine_km(geo[:, None, 0], geo[:, None, 1], geo[None, :, 0], geo[None, :, 1])
            spread = float(np.max(d))
        mixes = (len(labels) > 1 or (len(labels) == 1 and len(geo) > 0) or spread > mix_km
                 or any(lab in NOT_PLACES for lab in labels))
        out.append({"images": len(m["names"]), "labelled": dict(labels), "im2gps3k": int(len(geo)),
                    "im2gps3k_spread_km": round(spread, 1), "mixes_places": bool(mixes)})
    per_place = {}
    for p, c in sorted(counts.items(), key=lambda x: -x[1]):
        mine = [x for x in out if x["labelled"] and max(x["labelled"], key=x["labelled"].get) == p]
        per_place[p] = {"photos": c, "models": len(mine), "registered": sum(x["labelled"].get(p, 0) for x in mine)}
    big = [p for p, c in counts.items() if c >= 5 and p not in NOT_PLACES]
    return {"models": len(out), "registered": sum(x["images"] for x in out),
            "models_mixing_places": sum(x["mixes_places"] for x in out),
            "models_of_labelled_photos": sum(bool(x["labelled"]) for x in out),
            "models_of_im2gps3k_photos_only": sum(not x["labelled"] for x in out),
            "registered_labelled": sum(sum(x["labelled"].values()) for x in out),
            "registered_im2gps3k": sum(x["im2gps3k"] for x in out),
            "places_with_5_photos_one_model": sum(per_place[p]["models"] == 1 for p in big),
            "places_with_5_photos": len(big), "per_place": per_place, "detail": out}


def read_models(db: Path) -> list[dict]:
    from index.store import Store

    store = Store(db, read_only=True)
    try:
        rows = store.con.execute(
            "SELECT p.reconstruction_id, i.path FROM image_poses p JOIN images i USING (image_id) "
            "ORDER BY p.reconstruction_id, i.path").fetchall()
    finally:
        store.close()
    models: dict = {}
    for rid, path in rows:
        models.setdefault(rid, []).append(path)
    return [{"names": v} for v in sorted(models.values(), key=len, reverse=True)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, help="work in this folder and keep it (links, gps.csv, pm.duckdb)")
    ap.add_argument("--replace", action="store_true", help="with --keep: start over from an empty database")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--mix-km", type=float, default=25.0)
    ap.add_argument("--alone-json", default=str(result_path("sfm_mixed")),
                    help="an earlier bench/sfm_mixed.py JSON: the labelled photos indexed alone (cached)")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    if not (IM2GPS / "gps.csv").is_file() or not (DATA / "INDEX.csv").is_file():
        print(f"skip: {DATA} is absent")
        return
    rep = {**run_started()}
    with (contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="distractors-")) as tmp:
        tmp = Path(tmp)
        db = tmp / "pm.duckdb"
        if db.exists() and args.replace:
            for f in (db, tmp / "pm.duckdb.wal"):
                f.unlink(missing_ok=True)
        if db.exists():
            sys.exit(f"{db} exists: give an empty folder to --keep (or --replace)")
        label_of, gps_of = link_collection(tmp / "photos")
        rep["photos"] = {"labelled": len(label_of), "im2gps3k": len(gps_of)}
        cmd = [sys.executable, "-m", "placemine", "index", str(tmp / "photos"), "--db", str(db),
               "--gps-csv", str(tmp / "gps.csv"), "--json"]
        if args.workers:
            cmd += ["--workers", str(args.workers)]
        timing: dict = {}
        with timed(timing, "index"):
            proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"placemine index failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
        # ru_maxrss of the children: the largest single process (coordinator or a worker)
        peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 ** 2
        (tmp / "index.json").write_text(proc.stdout)  # kept beside the database with --keep
        stages = json.loads(proc.stdout)
        t = timing["index"]
        rep["placemine_index"] = {
            "seconds": round(t["seconds"], 1), "loadavg": [t["loadavg_start"], t["loadavg_end"]],
            "peak_rss_gb_largest_process": round(peak_gb, 2),
            "stage_s": {k: v.get("seconds") for k, v in _stage_summaries(stages).items()},
            "stages": _stage_summaries(stages)}
        rep["models"] = model_report(read_models(db), label_of, gps_of, args.mix_km)
    alone = Path(args.alone_json)
    if alone.is_file():
        a = json.loads(alone.read_text()).get("placemine", {})
        rep["labelled_alone_cached"] = {
            "source": f"{alone.name} (cached, other run: shown, not divided into)",
            **{k: a.get(k) for k in ("seconds", "models", "registered", "models_mixing_places",
                                     "places_with_5_photos_one_model", "places_with_5_photos")},
            "per_place_registered": {p: v["registered"] for p, v in a.get("per_place", {}).items()}}
    run_finished(rep)
    m = rep["models"]
    print(f"placemine index of {len(label_of)} labelled + {len(gps_of)} Im2GPS3k photos: "
          f"{rep['placemine_index']['seconds']:.0f} s (load {t['loadavg_start'][0]} -> {t['loadavg_end'][0]}), "
          f"peak RSS {peak_gb:.2f} GB (largest process)")
    print("  stages: " + ", ".join(f"{k} {v:.0f} s" for k, v in rep["placemine_index"]["stage_s"].items()
                                   if isinstance(v, (int, float))))
    print(f"  {m['models']} models, {m['registered']} photos registered ({m['registered_labelled']} labelled, "
          f"{m['registered_im2gps3k']} Im2GPS3k); {m['models_mixing_places']} models mix places; "
          f"{m['places_with_5_photos_one_model']} of {m['places_with_5_photos']} labelled places of >= 5 photos "
          f"in one model; {m['models_of_im2gps3k_photos_only']} models of Im2GPS3k photos only")
    Path(args.json).write_text(json.dumps(rep, indent=1, default=str))


def _stage_summaries(out) -> dict:
    """The ``--json`` output's stage -> summary mapping (whatever wraps it)."""
    if isinstance(out, dict) and "stages" in out and isinstance(out["stages"], dict):
        return out["stages"]
    return {k: v for k, v in out.items() if isinstance(v, dict)} if isinstance(out, dict) else {}


if __name__ == "__main__":
    main()
