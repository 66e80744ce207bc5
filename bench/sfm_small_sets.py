"""Small, hard sets registered together: photos registered per set, by placemine and pycolmap.

Issue 38 item 3. The issue's own 62-photo set (a street by day and night from phones and a
camera, a tower, a courtyard, a museum, a statue) is not in ``../shared/data``; this builds the
measurement on the small real sets that are there. Two folders, each a flat folder of several
small sets together (as a user's folder of photos, file names ``<folder>__<file>``):

- ``tune`` (settings may be chosen on it): every place label of ``INDEX.csv`` with 4 to 12
  photos, but for the ones :data:`features_common.NOT_PLACES` names and UKBench's 4-view
  object groups: sacre_coeur (12 Flickr photos of many devices, one at night), sceaux_castle,
  fountain-P11, object_kermit, object_ET_doll, Herz-Jesus-P8, piazza_san_marco (5 Internet
  photos), london_bridge (4 Internet photos), chateau_maupertuis: 75 photos;
- ``report`` (nothing chosen on it: ``validation/``): its five sets, those above 12 photos cut
  to 10 evenly spaced over their sorted names: Reichstag (Flickr, day and dusk), the Lund
  portal, the drone-circled building, Brighton Beach (drone), the fox (indoor): 51 photos.

Each folder is indexed by placemine (every stage of ``placemine index`` up to reconstruct,
defaults; ``--variant`` adds other match / reconstruct settings, each from the same features
and candidate pairs) and by pycolmap's own pipeline (extract, exhaustive matching, incremental
mapping at its default ``min_model_size`` 10 and again at 3), in the same run. Per set: photos,
photos in its best model (the model holding most of them), models holding its photos, and
whether it reached the issue's bar (at least 5 photos, or all of a smaller set, in one model).
Per run: models mixing sets (a model holding photos of two labels: worse than two small
models) and photos registered into another set's model.

Photos are read at ``--max-image-size`` (1024 by default: the Strecha, Sceaux and drone photos
are downscaled to spare the shared CPU; both pipelines the same). placemine runs its stages in
one process (``workers=1``) so its CPU time is that process'.

    .venv/bin/python bench/sfm_small_sets.py [--splits tune report] [--variant NAME JSON] [--json out]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import multiprocessing as mp
import resource
import shutil
import sys
import tempfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from colmap_reference import map_database, reference_pipeline  # noqa: E402
from features_common import NOT_PLACES  # noqa: E402
from measure import result_path, run_finished, run_started, timed  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
MAX_WHOLE = 12  # sets up to this many photos are taken whole
CUT_TO = 10  # larger (validation) sets: this many photos, evenly spaced over sorted names
BAR = 5  # the bar: at least 5 photos of a set in one model (all of a smaller set)


def select(split: str) -> list[tuple[Path, str, str]]:
    """``(photo, place label, linked name)`` of a split, by the rule of the module docstring."""
    if split == "tune":
        rows = list(csv.DictReader(open(DATA / "INDEX.csv")))
        base = DATA
    else:
        rows = list(csv.DictReader(open(DATA / "validation" / "INDEX.csv")))
        base = DATA / "validation"
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["place_label"], []).append(r)
    out = []
    for label, rs in sorted(by.items()):
        if label in NOT_PLACES or label.startswith("ukbench_"):
            continue
        if split == "tune" and not 4 <= len(rs) <= MAX_WHOLE:
            continue
        rs = sorted(rs, key=lambda r: r["relpath"])
        if len(rs) > MAX_WHOLE:
            rs = [rs[int(k)] for k in np.linspace(0, len(rs) - 1, CUT_TO).round().astype(int)]
        for r in rs:
            p = base / r["relpath"]
            out.append((p, label, r["relpath"].replace("/images/", "/").replace("/", "__")))
    return out


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def placemine_variants(work: Path, photos: Path, max_image_size: int, variants: dict[str, dict]) -> dict:
    """``placemine index`` up to reconstruct once per variant: the features, vanishing points
    and candidate pairs are made once; a variant with its own match settings matches again
    on a copy of that database, one with only reconstruct settings maps again (redo)."""
    from sfm_common import models_of

    from index.features import ExtractConfig
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from sfm.match import MatchConfig
    from sfm.reconstruct import ReconstructConfig, run_reconstruct

    out: dict = {}
    base = work / "base.duckdb"
    t: dict = {}
    c0 = _cpu_s()
    with timed(t, "s"):
        store = Store(base)
        try:
            run_pipeline(store, str(photos), until="retrieve", workers=1,
                         configs={"extract": ExtractConfig(max_image_size=max_image_size)})
        finally:
            store.close()
    out["_shared"] = {"seconds": t["s"]["seconds"], "cpu_s": round(_cpu_s() - c0, 1)}
    dbs: dict[str, Path] = {}
    for name, kw in variants.items():
        mkey = json.dumps(kw.get("match", {}), sort_keys=True)
        c0, t = _cpu_s(), {}
        with timed(t, "s"):
            if mkey not in dbs:
                dbs[mkey] = work / f"m{len(dbs)}.duckdb"
                if not dbs[mkey].exists():  # (a kept --work folder resumes where it stopped)
                    shutil.copy(base, dbs[mkey])
                store = Store(dbs[mkey])
                try:
                    rep = run_pipeline(store, None, until="reconstruct", workers=1,
                                       configs={"extract": ExtractConfig(max_image_size=max_image_size),
                                                "match": MatchConfig(**kw.get("match", {})),
                                                "reconstruct": ReconstructConfig(**kw.get("reconstruct", {}))})
                    match = rep["match"]
                    models = models_of(store)
                finally:
                    store.close()
            else:
                store = Store(dbs[mkey])
                try:
                    run_reconstruct(store, ReconstructConfig(**kw.get("reconstruct", {})), workers=1, redo=True)
                    models = models_of(store)
                    match = None
                finally:
                    store.close()
        out[name] = {"models": models, "seconds": t["s"]["seconds"], "cpu_s": round(_cpu_s() - c0, 1),
                     "loadavg": [t["s"]["loadavg_start"], t["s"]["loadavg_end"]],
                     "match": None if match is None else {k: match.get(k) for k in ("pairs", "verified")}}
    return out


def pycolmap_runs(photos: Path, work: Path, max_image_size: int) -> dict:
    """pycolmap's pipeline at its default ``min_model_size`` (10), and the same database mapped at 3."""
    c0, t = _cpu_s(), {}
    with timed(t, "s"):
        ref = reference_pipeline(photos, work, max_image_size)
    out = {"pycolmap": {"models": ref["models"], "seconds": t["s"]["seconds"], "cpu_s": round(_cpu_s() - c0, 1),
                        "loadavg": [t["s"]["loadavg_start"], t["s"]["loadavg_end"]],
                        "match": {"pairs": ref["pairs"], "verified": ref["verified_pairs"]}}}
    c0, t = _cpu_s(), {}
    with timed(t, "s"):
        models = map_database(work / "database.db", photos, work / "sparse-3", 3)
    out["pycolmap min_model_size=3"] = {"models": models, "seconds": t["s"]["seconds"],
                                        "cpu_s": round(_cpu_s() - c0, 1),
                                        "loadavg": [t["s"]["loadavg_start"], t["s"]["loadavg_end"]],
                                        "note": "mapping only, on the database above"}
    return out


def score(models: list[dict], label_of: dict[str, str]) -> dict:
    """Per set and per run: registration in one model, mixing."""
    counts = Counter(label_of.values())
    labels = [Counter(label_of[Path(n).name] for n in m["names"]) for m in models]
    per: dict = {}
    for lab, n in sorted(counts.items()):
        in_models = [c[lab] for c in labels if c[lab]]
        best = max(in_models, default=0)
        per[lab] = {"photos": n, "best_model": best, "models": len(in_models),
                    "registered": sum(in_models), "bar": best >= min(BAR, n)}
    mixing = [dict(c) for c in labels if len(c) > 1]
    intruders = sum(sum(c.values()) - max(c.values()) for c in labels if c)
    return {"sets": per, "sets_at_bar": sum(r["bar"] for r in per.values()), "n_sets": len(per),
            "registered": sum(len(m["names"]) for m in models), "models": len(models),
            "models_mixing_sets": len(mixing), "mixing_detail": mixing, "photos_in_another_sets_model": intruders}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--splits", nargs="*", default=["tune", "report"])
    ap.add_argument("--max-image-size", type=int, default=1024)
    ap.add_argument("--variant", nargs=2, action="append", default=[], metavar=("NAME", "JSON"),
                    help='another placemine setting, e.g. default2 \'{"reconstruct": {"min_component_images": 3}, '
                         '"match": {"min_two_view_inliers": 12}}\'')
    ap.add_argument("--no-pycolmap", action="store_true")
    ap.add_argument("--no-placemine", action="store_true")
    ap.add_argument("--work", default=None, help="work in this folder and keep it; a rerun with the same folder "
                    "resumes (placemine's stages resume, pycolmap starts again)")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    variants = {"default": {}, **{n: json.loads(j) for n, j in args.variant}}
    report = run_started()
    report.update({"max_image_size": args.max_image_size, "variants": variants, "bar": BAR})
    spawn = mp.get_context("spawn")
    with (contextlib.nullcontext(args.work) if args.work else tempfile.TemporaryDirectory(prefix="small-sets-")) as tmp:
        for split in args.splits:
            rows = select(split)
            photos = Path(tmp) / split / "photos"
            photos.mkdir(parents=True, exist_ok=True)
            for p, _, name in rows:
                if not (photos / name).is_symlink():
                    (photos / name).symlink_to(p.resolve())
            label_of = {name: lab for _, lab, name in rows}
            runs: dict = {}
            if not args.no_placemine:
                with ProcessPoolExecutor(1, mp_context=spawn) as pool:
                    runs = pool.submit(placemine_variants, Path(tmp) / split, photos, args.max_image_size,
                                       variants).result()
            out: dict = {"photos": len(rows), "sets": dict(sorted(Counter(label_of.values()).items())),
                         "placemine_shared_stages": runs.pop("_shared", None)}
            for name, res in runs.items():
                out[f"placemine {name}"] = {**score(res["models"], label_of),
                                            **{k: res[k] for k in ("seconds", "cpu_s", "loadavg", "match")}}
            if not args.no_pycolmap:
                with ProcessPoolExecutor(1, mp_context=spawn) as pool:
                    ref = pool.submit(pycolmap_runs, photos, Path(tmp) / split / "colmap", args.max_image_size).result()
                shutil.rmtree(Path(tmp) / split / "colmap", ignore_errors=True)
                for name, res in ref.items():
                    out[name] = {**score(res["models"], label_of),
                                 **{k: res[k] for k in ("seconds", "cpu_s", "loadavg") if k in res},
                                 **({"match": res["match"]} if "match" in res else {})}
            report[split] = out
            print(json.dumps({split: out}, indent=1, default=str), flush=True)
    run_finished(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
