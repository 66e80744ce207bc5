"""Objects and events (issue 35 part 2): how many synthetic places summarize labels right.

Synthetic collections made with ``placemine synth --time-span ... --events M`` know each place's
kind (``ground_truth.json``: ``places[name].kind``). Three measurements:

1. **Thresholds, chosen on training seeds.** Collections of seeds ``--train`` (each with its
   own time span, 20 days to 2 years, and photos per place, 8 to 30: a short span crowds an
   object's visits into few days, the hard case) are ingested (EXIF time, Model, Artist, and the
   tags CSV, read as the summarize stage reads them) and every place's photos -- the place
   known from its folder -- go through :func:`summarize.kinds.cluster_kinds` for a grid of
   ``event_share`` x ``tagged_share`` x ``min_photographers``. The best setting on the
   training seeds is printed beside the shipped defaults (:class:`summarize.kinds.KindConfig`).
2. **Accuracy on other seeds** (``--test``) with the shipped defaults: the figure reported
   (goal >= 90 %).
3. **End to end** (``--e2e SEED``): one collection through ``placemine index`` (every stage,
   summarize's place kinds included); each place found is matched to the ground-truth place
   holding most of its photos.

With ``--real DIR...`` the folders (e.g. ``../shared/data/webcam_tilde``) are indexed too and
their places' and landmark clusters' kinds printed with the evidence (no ground truth: the
webcams are fixed cameras over months, objects by any reading).

    .venv/bin/python bench/events.py [--train 100-105] [--test 200-205] [--e2e 300]
        [--real ../shared/data/webcam_tilde] [--json bench/results/events.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import result_path, run_started, timed, write_report  # noqa: E402

SPANS_DAYS = (20, 60, 180, 365, 730)
PER_PLACE = (8, 12, 20, 30)


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def _collection_config(seed: int, places: int, size: tuple[int, int]):
    """A collection of its own time span and photos per place (drawn from the seed)."""
    import datetime as dt

    from placemine.synth import SynthConfig

    rng = np.random.default_rng([seed, 99])
    days = int(rng.choice(SPANS_DAYS))
    start = dt.date(2014, 1, 1) + dt.timedelta(days=int(rng.integers(0, 365)))
    span = f"{start.isoformat()}:{(start + dt.timedelta(days=days - 1)).isoformat()}"
    return SynthConfig(places=places, per_place=int(rng.choice(PER_PLACE)), regions=2, width=size[0],
                       height=size[1], seed=seed, time_span=span, events=max(1, round(places / 3)))


def _place_inputs(base: Path, seed: int, places: int, size, cache: Path | None = None) -> dict:
    """Generate and ingest one collection; the kind inputs of its place photos and the truth
    (kept in ``cache`` when given: a rerun of the grid then skips rendering)."""
    import pickle

    cached = cache / f"inputs_{seed}_{places}_{size[0]}x{size[1]}.pkl" if cache else None
    if cached is not None and cached.is_file():
        return pickle.loads(cached.read_bytes())
    from index.ingest import IngestConfig, run_ingest
    from index.store import Store
    from placemine.synth import TAGS_CSV, generate
    from summarize.stage import kind_inputs

    cfg = _collection_config(seed, places, size)
    out = base / f"synth_{seed}"
    gt = generate(out, cfg, workers=1)
    names = sorted(gt["places"])
    with Store(base / f"synth_{seed}.duckdb") as store:
        run_ingest(store, out, IngestConfig(tags_csv=str(out / TAGS_CSV)), workers=1)
        inp = kind_inputs(store)
    folder = [Path(p).parent.name for p in inp["path"]]
    inp["labels"] = np.array([names.index(f) if f in names else -1 for f in folder], np.int64)
    inp["truth"] = [gt["places"][n]["kind"] for n in names]
    inp["names"] = names
    inp["config"] = {"seed": seed, "time_span": cfg.time_span, "per_place": cfg.per_place, "events": cfg.events}
    shutil.rmtree(out, ignore_errors=True)
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        cached.write_bytes(pickle.dumps(inp))
    return inp


def _accuracy(inputs: list[dict], cfg) -> tuple[float, list[dict]]:
    from summarize.kinds import cluster_kinds

    rows = []
    for inp in inputs:
        k = cluster_kinds(inp["labels"], inp["t_days"], inp["photographer"],
                          (inp["tag_photo"], inp["tag_id"], inp["vocab"]), len(inp["names"]), cfg)
        for j, name in enumerate(inp["names"]):
            rows.append({"seed": inp["config"]["seed"], "place": name, "truth": inp["truth"][j],
                         "kind": str(k.kind[j]), "window_share": round(float(k.window_share[j]), 3),
                         "n_days": int(k.n_days[j]), "window_photographers": int(k.window_photographers[j]),
                         "event_tag_share": round(float(k.event_tag_share[j]), 3)})
    right = sum(r["kind"] == r["truth"] for r in rows)
    return right / max(len(rows), 1), rows


def _grid(inputs: list[dict], base_cfg) -> list[dict]:
    out = []
    shares = [round(x, 2) for x in np.arange(0.3, 0.85, 0.05)]
    for es, ts, mp in itertools.product(shares, [0.2, 0.25, 0.3, 0.35, 0.4, 0.5], range(1, 9)):
        if ts > es:
            continue
        acc, _ = _accuracy(inputs, replace(base_cfg, event_share=es, tagged_share=ts, min_photographers=mp))
        out.append({"event_share": float(es), "tagged_share": ts, "min_photographers": mp,
                    "accuracy": round(acc, 4)})
    return out


def _plateau_centre(plateau: list[dict]) -> dict:
    """The setting in the middle of the best ones: median min_photographers, then median
    event_share among those, then median tagged_share (far from every edge of the plateau)."""
    def mid(rows, key):
        vals = sorted({r[key] for r in rows})
        v = vals[len(vals) // 2]
        return [r for r in rows if r[key] == v]

    rows = mid(mid(mid(plateau, "min_photographers"), "event_share"), "tagged_share")
    return rows[0]


def _end_to_end(base: Path, seed: int, places: int, size) -> dict:
    """One collection through every stage; places found vs the ground truth."""
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from placemine.synth import TAGS_CSV, generate
    from summarize.readers import read_place_summaries, read_view_clusters

    cfg = _collection_config(seed, places, size)
    out = base / f"e2e_{seed}"
    gt = generate(out, cfg)
    timings: dict = {}
    with timed(timings, "index"), Store(base / "e2e.duckdb") as store:
        run_pipeline(store, str(out), tags_csv=str(out / TAGS_CSV), skip={"describe"})
    with Store(base / "e2e.duckdb", read_only=True) as store:
        from index.images import read_images

        im = read_images(store, columns=["path"])
        folder = dict(zip(im["image_id"].tolist(), [Path(p).parent.name for p in im["path"]], strict=True))
        vc = read_view_clusters(store)
        rows = []
        for p in read_place_summaries(store):
            members = vc["image_id"][vc["component_id"] == p["component_id"]]
            names, counts = np.unique([folder[int(i)] for i in members], return_counts=True)
            name = str(names[np.argmax(counts)])
            truth = gt["places"].get(name, {}).get("kind")
            rows.append({"component_id": p["component_id"], "place": name, "photos": int(p["n_photos"]),
                         "truth": truth, "kind": p["kind"], "evidence": p["kind_evidence"]})
    found = {r["place"] for r in rows}
    right = sum(r["kind"] == r["truth"] for r in rows)
    return {"config": {"seed": seed, "time_span": cfg.time_span, "per_place": cfg.per_place,
                       "places": places, "events": cfg.events, "size": list(size)},
            "index": timings["index"], "places_found": len(rows),
            "ground_truth_places_found": len(found & set(gt["places"])),
            "accuracy": round(right / max(len(rows), 1), 4), "places": rows}


def _real(base: Path, folders: list[str]) -> dict:
    """Index real folders (copied side by side) and list their places' and landmark clusters' kinds."""
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from summarize.readers import read_geo_clusters, read_place_summaries, read_view_clusters

    photos = base / "real"
    for f in folders:
        shutil.copytree(f, photos / Path(f).name)
    timings: dict = {}
    with timed(timings, "index"), Store(base / "real.duckdb") as store:
        run_pipeline(store, str(photos), skip={"describe"})
    with Store(base / "real.duckdb", read_only=True) as store:
        from index.images import read_images

        im = read_images(store, columns=["path"])
        path = dict(zip(im["image_id"].tolist(), im["path"].tolist(), strict=True))
        vc = read_view_clusters(store)
        places = []
        for p in read_place_summaries(store):
            members = vc["image_id"][vc["component_id"] == p["component_id"]]
            dirs, counts = np.unique([str(Path(path[int(i)]).parent) for i in members], return_counts=True)
            places.append({"component_id": p["component_id"], "folder": str(dirs[np.argmax(counts)]),
                           "photos": int(p["n_photos"]), "kind": p["kind"], "evidence": p["kind_evidence"]})
        landmarks = [{"cluster_id": g["cluster_id"], "photos": g["n_photos"], "kind": g["kind"],
                      "evidence": g["kind_evidence"]} for g in read_geo_clusters(store, "landmark")]
    return {"folders": folders, "index": timings["index"], "places": places, "landmarks": landmarks}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", default="100-105")
    ap.add_argument("--test", default="200-205")
    ap.add_argument("--places", type=int, default=12)
    ap.add_argument("--size", default="64x48", help="photo size of the train/test collections")
    ap.add_argument("--e2e", type=int, default=None, help="seed of an end-to-end collection (320x240)")
    ap.add_argument("--e2e-places", type=int, default=8)
    ap.add_argument("--real", nargs="*", default=[])
    ap.add_argument("--json", default=str(result_path(__file__)))
    ap.add_argument("--cache", default=None, help="keep the ingested train/test inputs here (reruns skip rendering)")
    args = ap.parse_args()
    from summarize.kinds import KindConfig

    size = tuple(int(v) for v in args.size.split("x"))
    report = run_started()
    shipped = KindConfig()
    with tempfile.TemporaryDirectory(prefix="events-") as tmp:
        base = Path(tmp)
        with timed(report, "generate_ingest"):
            cache = Path(args.cache) if args.cache else None
            train = [_place_inputs(base, s, args.places, size, cache) for s in _seeds(args.train)]
            test = [_place_inputs(base, s, args.places, size, cache) for s in _seeds(args.test)]
        grid = _grid(train, shipped)
        best = max(g["accuracy"] for g in grid)
        plateau = [g for g in grid if g["accuracy"] == best]
        centre = _plateau_centre(plateau)
        chosen = replace(shipped, **{k: centre[k] for k in ("event_share", "tagged_share", "min_photographers")})
        train_acc, _ = _accuracy(train, shipped)
        test_acc, test_rows = _accuracy(test, shipped)
        chosen_test_acc, _ = _accuracy(test, chosen)
        report.update({
            "train_seeds": args.train, "test_seeds": args.test,
            "train_collections": [t["config"] for t in train], "test_collections": [t["config"] for t in test],
            "shipped": {"event_share": shipped.event_share, "tagged_share": shipped.tagged_share,
                        "min_photographers": shipped.min_photographers, "window_days": shipped.window_days},
            "train_best_accuracy": best, "train_best_settings": plateau, "train_chosen": centre,
            "shipped_is_train_chosen": chosen == shipped, "test_accuracy_train_chosen": round(chosen_test_acc, 4),
            "train_accuracy_shipped": round(train_acc, 4), "test_accuracy_shipped": round(test_acc, 4),
            "test_places": len(test_rows), "test_events": sum(r["truth"] == "event" for r in test_rows),
            "test_wrong": [r for r in test_rows if r["kind"] != r["truth"]]})
        print(f"train seeds {args.train}: {sum(len(t['names']) for t in train)} places; best accuracy "
              f"{best:.3f} at {len(plateau)} settings, their centre {centre} (test {chosen_test_acc:.3f}; "
              f"{'the shipped defaults' if chosen == shipped else 'NOT the shipped defaults'})")
        print(f"shipped (event_share {shipped.event_share}, tagged_share {shipped.tagged_share}, "
              f"min_photographers {shipped.min_photographers}): train {train_acc:.3f}, "
              f"test seeds {args.test} {test_acc:.3f} of {len(test_rows)} places "
              f"({report['test_events']} events); wrong: {len(report['test_wrong'])}")
        if args.e2e is not None:
            report["end_to_end"] = e2e = _end_to_end(base, args.e2e, args.e2e_places, (320, 240))
            print(f"end to end (seed {args.e2e}): {e2e['places_found']} places found "
                  f"({e2e['ground_truth_places_found']} of {args.e2e_places} ground-truth places), "
                  f"accuracy {e2e['accuracy']:.3f}; index {e2e['index']['seconds']:.0f} s")
        if args.real:
            report["real"] = real = _real(base, args.real)
            for p in real["places"]:
                print(f"real place {p['component_id']} ({p['folder']}, {p['photos']} photos): {p['kind']} "
                      f"{json.dumps(p['evidence'])}")
            for g in real["landmarks"]:
                print(f"real landmark cluster {g['cluster_id']} ({g['photos']} photos): {g['kind']}")
    write_report(report, args.json)


if __name__ == "__main__":
    main()
