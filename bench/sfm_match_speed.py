"""Per-pair cost of the match stage, old (brute force both ways, fixed RANSAC trials) vs new.

A fixed sample of 200 real candidate pairs: the ones `placemine retrieve` (k = 20, spatial
re-ranking) proposed among 60 photos of ../shared/data (Sacre Coeur, Sceaux, Lund, Kermit,
fountain-P11, a ukbench group and unrelated geotagged photos), drawn with seed 0. The photos
are ingested and extracted as `placemine index` does (1600 px, 8192 SIFT max) into a
temporary database; then each matcher runs over the pairs in this process, one thread,
grouped as `run_match` groups them, and the script reports CPU seconds per pair
(``time.process_time``: load-independent, unlike wall time), verified pairs, inliers, and
how many of the exact matcher's putative matches the approximate one finds.

Matchers:
  old    the code before this bench: faiss brute force a->b (k=2) and b->a (k=1), then
         COLMAP's two-view estimator with a fixed 10,000-trial cap;
  exact  one brute-force search (b->a, k=2) + exact mutual check on the candidates, the
         F/H screen and the adaptive trial cap (``MatchConfig(nn="exact")``);
  ivf_faiss  the default before issue 12's matching work (``MatchConfig(nn="ivf-faiss")``):
         as exact, but a per-image faiss inverted file (``IndexIVFFlat``), descriptors
         prepared and indexes built again in every group of pairs;
  ivf    the default (``MatchConfig()``): the same inverted file scored list by list with
         matrix products, and a photo's prepared descriptors and index kept across groups
         (``sfm.verify.DescriptorCache``, ``cache_mb`` per worker) as ``match_group`` does.

    .venv/bin/python bench/sfm_match_speed.py [--json bench/results/sfm_match_speed.json] [--db DB]

``--db`` keeps (and reuses) the extracted features; about 3 min on 2 idle cores.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one thread: CPU seconds per pair, comparable
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import timed  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

PHOTOS = [
    "bundler_kermit/images/kermit000.jpg",
    "bundler_kermit/images/kermit001.jpg",
    "bundler_kermit/images/kermit002.jpg",
    "bundler_kermit/images/kermit003.jpg",
    "bundler_kermit/images/kermit004.jpg",
    "geotagged_misc/images/Lychee__aarhus.jpg",
    "geotagged_misc/images/Lychee__hochuferweg.jpg",
    "geotagged_misc/images/Lychee__mongolia.jpeg",
    "geotagged_misc/images/Lychee__train.jpg",
    "geotagged_misc/images/exif-samples__87_OSError.jpg",
    "geotagged_misc/images/exif-samples__HMD_Nokia_8.3_5G.jpg",
    "geotagged_misc/images/exif-samples__iphone_hdr_NO.jpg",
    "geotagged_misc/images/metadata-extractor-images__Apple_iPhone_4.jpg",
    "hloc_sacre_coeur/images/02928139_3448003521.jpg",
    "hloc_sacre_coeur/images/03903474_1471484089.jpg",
    "hloc_sacre_coeur/images/10265353_3838484249.jpg",
    "hloc_sacre_coeur/images/17295357_9106075285.jpg",
    "hloc_sacre_coeur/images/32809961_8274055477.jpg",
    "hloc_sacre_coeur/images/44120379_8371960244.jpg",
    "hloc_sacre_coeur/images/51091044_3486849416.jpg",
    "hloc_sacre_coeur/images/60584745_2207571072.jpg",
    "hloc_sacre_coeur/images/71295362_4051449754.jpg",
    "hloc_sacre_coeur/images/93341989_396310999.jpg",
    "lightglue_assets/images/sacre_coeur1.jpg",
    "lightglue_assets/images/sacre_coeur2.jpg",
    "opensfm_lund/images/01.jpg",
    "opensfm_lund/images/02.jpg",
    "opensfm_lund/images/03.jpg",
    "opensfm_lund/images/04.jpg",
    "opensfm_lund/images/05.jpg",
    "opensfm_lund/images/06.jpg",
    "opensfm_lund/images/07.jpg",
    "opensfm_lund/images/08.jpg",
    "opensfm_lund/images/09.jpg",
    "opensfm_lund/images/10.jpg",
    "opensfm_lund/images/11.jpg",
    "opensfm_lund/images/12.jpg",
    "opensfm_lund/images/13.jpg",
    "opensfm_lund/images/14.jpg",
    "opensfm_lund/images/15.jpg",
    "opensfm_lund/images/16.jpg",
    "sceaux_castle/images/100_7100.JPG",
    "sceaux_castle/images/100_7101.JPG",
    "sceaux_castle/images/100_7102.JPG",
    "sceaux_castle/images/100_7103.JPG",
    "sceaux_castle/images/100_7104.JPG",
    "sceaux_castle/images/100_7105.JPG",
    "sceaux_castle/images/100_7106.JPG",
    "sceaux_castle/images/100_7107.JPG",
    "sceaux_castle/images/100_7108.JPG",
    "sceaux_castle/images/100_7109.JPG",
    "sceaux_castle/images/100_7110.JPG",
    "strecha/fountain-P11/images/0000.jpg",
    "strecha/fountain-P11/images/0001.jpg",
    "strecha/fountain-P11/images/0002.jpg",
    "strecha/fountain-P11/images/0003.jpg",
    "ukbench_first56/images/ukbench00012.jpg",
    "ukbench_first56/images/ukbench00013.jpg",
    "ukbench_first56/images/ukbench00014.jpg",
    "ukbench_first56/images/ukbench00015.jpg",
]
PAIRS = """
0-2 0-5 0-11 0-23 0-28 0-30 0-35 0-51 1-11 1-19 1-40 1-51 2-4 2-15 2-26 2-35 2-40 3-6 3-11 3-15
3-16 3-22 3-26 4-21 4-26 5-9 5-11 5-16 5-35 5-43 5-44 5-50 5-59 6-37 6-39 6-41 6-59 7-22 7-42
7-43 7-49 7-50 8-17 8-23 8-30 9-24 9-38 9-41 10-13 10-18 10-26 10-41 11-12 11-18 11-23 11-25
11-27 11-28 11-35 11-36 11-38 11-40 11-45 11-47 11-49 11-59 12-15 12-17 12-23 12-26 13-19 13-20
13-26 13-29 13-34 13-36 13-37 13-39 13-45 13-47 13-58 14-17 14-22 14-26 14-28 14-41 15-21 15-45
15-52 15-53 16-24 16-27 16-31 16-38 16-40 16-45 16-46 16-48 17-18 17-19 17-52 17-55 18-20 19-21
19-23 19-24 19-27 19-29 19-35 19-36 19-40 19-48 20-22 20-23 20-26 20-52 20-55 21-28 21-41 21-53
22-23 22-49 23-28 23-38 23-53 24-26 25-29 25-32 25-39 26-28 26-29 26-30 26-33 26-36 26-43 26-48
26-51 26-53 26-55 27-28 27-29 27-39 27-40 27-56 28-40 28-43 28-44 28-54 28-59 29-31 29-32 29-52
29-54 29-58 30-34 30-45 30-47 30-50 30-51 30-57 31-32 31-33 31-37 32-35 32-51 33-35 33-51 34-35
34-37 34-38 35-36 36-37 36-38 37-38 37-51 38-39 40-50 40-51 41-42 41-43 41-44 42-49 42-51 43-47
43-49 43-51 44-45 44-46 44-48 44-49 44-50 45-46 45-49 46-47 47-50 48-49 49-51 56-57 57-59 58-59
"""


def _features(db: Path, photo_list: list[str] | None = None, root: Path = DATA) -> tuple[dict, dict, dict]:
    """Ingest + extract ``photo_list`` (default :data:`PHOTOS`, paths under ``root``), reusing
    ``db`` when it has them: features, cameras, ids."""
    from index.features import ExtractConfig, run_extract
    from index.ingest import run_ingest
    from index.store import Store
    from sfm.inputs import read_features, read_image_table
    from sfm.match import camera_specs

    photos = db.parent / "photos"
    for rel in PHOTOS if photo_list is None else photo_list:
        dst = photos / rel
        if not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(root / rel, dst)
    with Store(db) as store:
        run_ingest(store, photos)
        run_extract(store, ExtractConfig(max_image_size=1600), progress=False)
        im = read_image_table(store)
        feats = read_features(store)
    id_of = {str(p): int(i) for i, p in zip(im["image_id"], im["path"], strict=True)}
    return feats, camera_specs(im), id_of


def _old_match(xa, xb, ratio):
    """The matcher before: faiss a->b (k=2) with the ratio test, b->a (k=1) mutual check."""
    import faiss

    d_ab, i_ab = faiss.knn(xa, xb, 2)
    d_ab = np.sqrt(np.maximum(d_ab, 0))
    ia = np.nonzero(d_ab[:, 0] < ratio * d_ab[:, 1])[0]
    ib = i_ab[ia, 0]
    if len(ia):
        _, i_ba = faiss.knn(xb, xa, 1)
        ok = i_ba[ib, 0] == ia
        ia, ib = ia[ok], ib[ok]
    return np.stack([ia, ib], axis=1).astype(np.int64)


def _run(name, pairs, feats, specs, cfg, old=False, cache=False):
    """Match + verify every pair the way ``sfm.verify.match_group`` does, timing each part
    (``cache``: descriptors and indexes kept across groups within ``cfg.cache_mb``)."""
    from dataclasses import replace

    from sfm.nn import DescriptorIndex, _match_indexed
    from sfm.nn import prepare_descriptors as _prepare
    from sfm.verify import DescriptorCache, _verify

    if old:
        cfg = replace(cfg, adaptive_trials=False, screen=False)
    t = {"prepare": 0.0, "index": 0.0, "nn": 0.0, "verify": 0.0}
    out = {}
    kept = DescriptorCache(int(cfg.cache_mb * 2**20) if cache else 0)
    for g in range(0, len(pairs), cfg.group_pairs):  # run_match's groups (pairs sorted by a)
        prepared, indexes = {}, {}
        for a, b in pairs[g:g + cfg.group_pairs]:
            c0 = time.process_time()
            for i in (a, b):
                if i not in prepared:
                    prepared[i] = kept.get(("prepared", i), lambda i=i: _prepare(feats[i][1], cfg.root_sift))
            c1 = time.process_time()
            if not old and a not in indexes:
                indexes[a] = kept.get(("index", a), lambda x=prepared[a]: DescriptorIndex(
                    x, cfg.nn, cfg.ivf_points_per_list, cfg.ivf_nprobe, cfg.seed))
            c2 = time.process_time()
            put = (_old_match(prepared[a], prepared[b], cfg.ratio) if old
                   else _match_indexed(indexes[a], prepared[b], cfg.ratio, cfg.mutual))
            c3 = time.process_time()
            r = _verify(feats[a][0], feats[b][0], put, specs[a], specs[b], cfg)
            c4 = time.process_time()
            for k, dt in zip(t, (c1 - c0, c2 - c1, c3 - c2, c4 - c3), strict=True):
                t[k] += dt
            out[(a, b)] = {"put": put, "verified": bool(r["verified"]), "n_inliers": int(r["n_inliers"]),
                           "model": r["model"], "cpu_s": c4 - c0}
    n = len(pairs)
    total = sum(t.values())
    rep = {"cpu_s_per_pair": round(total / n, 4), "split_cpu_s_per_pair": {k: round(v / n, 4) for k, v in t.items()},
           "verified": sum(o["verified"] for o in out.values()),
           "inliers_of_verified": sum(o["n_inliers"] for o in out.values() if o["verified"]),
           "putatives": sum(len(o["put"]) for o in out.values())}
    print(f"{name:6s} {rep}", flush=True)
    return rep, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None)
    ap.add_argument("--db", default=None, help="feature database to create or reuse")
    ap.add_argument("--ivf-variants", default="", help="also run these inverted files, e.g. 32:4,32:8 "
                                                       "(descriptors per list : lists probed)")
    args = ap.parse_args()
    import faiss

    from sfm.match import MatchConfig

    faiss.omp_set_num_threads(1)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="sfm-match-speed-") as tmp:
        db = Path(args.db) if args.db else Path(tmp) / "pm.duckdb"
        timings: dict = {}
        with timed(timings, "extract"):
            feats, specs, id_of = _features(db)
        extract_s = timings["extract"]["seconds"]
    pairs = sorted((min(p), max(p)) for p in ((id_of[PHOTOS[int(i)]], id_of[PHOTOS[int(j)]])
                                             for i, j in (tok.split("-") for tok in PAIRS.split())))
    n_feat = np.array([len(feats[i][1]) for i in {i for p in pairs for i in p}])
    print(f"{len(pairs)} pairs of {len(n_feat)} photos, features per photo mean {n_feat.mean():.0f} "
          f"(extract {extract_s:.0f} s wall), load {load[0]:.2f}", flush=True)
    reps, outs = {}, {}
    variants = [(f"ivf_{ppl}x{npr}", MatchConfig(ivf_points_per_list=int(ppl), ivf_nprobe=int(npr)), False)
                for ppl, npr in (v.split(":") for v in args.ivf_variants.split(",") if v.strip())]
    names = ["old", "exact", "ivf_faiss", "ivf", *(v[0] for v in variants)]
    for name, cfg, old in (("old", MatchConfig(), True), ("exact", MatchConfig(nn="exact"), False),
                           ("ivf_faiss", MatchConfig(nn="ivf-faiss"), False), ("ivf", MatchConfig(), False),
                           *variants):
        with timed(timings, name):
            reps[name], outs[name] = _run(name, pairs, feats, specs, cfg, old, cache=cfg.nn == "ivf")
        reps[name].update({k: timings[name][k] for k in ("loadavg_start", "loadavg_end")})
    ref = outs["exact"]  # the exact mutual ratio-test matches (ratio on b's side, as the new code)
    for name in names:
        o = outs[name]
        common = sum(len({tuple(r) for r in ref[p]["put"].tolist()} & {tuple(r) for r in o[p]["put"].tolist()})
                     for p in pairs)
        n_ref = sum(len(ref[p]["put"]) for p in pairs)
        v_old = {p for p in pairs if outs["old"][p]["verified"]}
        v = {p for p in pairs if o[p]["verified"]}
        reps[name].update({
            "putatives_shared_with_exact": round(common / max(1, n_ref), 4),
            "verified_only_here_vs_old": len(v - v_old), "verified_only_old": len(v_old - v)})
    # Pairs of two large images (>= 6,000 features each, as most 1600 px photos of the 226-photo
    # collection): brute force grows with Na x Nb, the inverted file with Na + Nb.
    big = [p for p in pairs if min(len(feats[p[0]][1]), len(feats[p[1]][1])) >= 6000]
    for name in names:
        reps[name]["large_pairs_cpu_s_per_pair"] = round(float(np.mean([outs[name][p]["cpu_s"] for p in big])), 4)
    ratios = {f"large pairs ({len(big)}) cpu per pair old/{k}": round(
        reps["old"]["large_pairs_cpu_s_per_pair"] / reps[k]["large_pairs_cpu_s_per_pair"], 2) for k in names[1:]}
    ratios.update({f"cpu per pair old/{k}": round(reps["old"]["cpu_s_per_pair"] / reps[k]["cpu_s_per_pair"], 2)
              for k in names[1:]})
    ratios.update({f"verified {k}/old": round(reps[k]["verified"] / max(1, reps["old"]["verified"]), 3)
                   for k in names[1:]})
    # this change: the matcher before it (faiss's IVF scanner, per-group preparation) / now
    ratios.update({
        "cpu per pair ivf_faiss/ivf": round(reps["ivf_faiss"]["cpu_s_per_pair"] / reps["ivf"]["cpu_s_per_pair"], 3),
        "nn cpu per pair ivf_faiss/ivf": round(reps["ivf_faiss"]["split_cpu_s_per_pair"]["nn"]
                                               / max(1e-9, reps["ivf"]["split_cpu_s_per_pair"]["nn"]), 3),
        "large pairs cpu per pair ivf_faiss/ivf": round(reps["ivf_faiss"]["large_pairs_cpu_s_per_pair"]
                                                        / reps["ivf"]["large_pairs_cpu_s_per_pair"], 3),
        "verified ivf/ivf_faiss": round(reps["ivf"]["verified"] / max(1, reps["ivf_faiss"]["verified"]), 3),
        "inliers_of_verified ivf/ivf_faiss": round(reps["ivf"]["inliers_of_verified"]
                                                   / max(1, reps["ivf_faiss"]["inliers_of_verified"]), 4)})
    rep = {"pairs": len(pairs), "photos": len(n_feat), "features_per_photo_mean": round(float(n_feat.mean()), 1),
           "load_avg_1min_at_start": round(load[0], 2), "load_avg_1min_at_end": round(os.getloadavg()[0], 2),
           "measure": "CPU seconds (time.process_time) in one process, one thread",
           "matchers": reps, "ratios": ratios, "timings": timings}
    print(json.dumps(rep, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1) + "\n")


if __name__ == "__main__":
    main()
