"""Scale by simulation: query latency and index memory of the inverted file at 100k and 1M images.

Postings are simulated, not extracted: each image draws ``--words-per-image`` (2,000) visual
words from a Zipf law (exponent ``--zipf``, 1.0) over ``--vocab`` (2^20) words, so word ``r``
is in an image with probability ``1 - exp(-2000 q_r)``. Postings are generated block by block
(65,536 images, the inverted file's own block) directly grouped by word -- per block and word a
binomial count of uniformly drawn images (drawn with replacement, so a few percent of the
frequent words' postings repeat an image) -- and the inverted file is built with the library's
``InvertedFile.fit_blocks`` and queried with its ``search`` (the code the pipeline runs).
The stop list is the pipeline default (df > max(5 % of images, 1,000)). Queries are fresh
Zipf draws.

    .venv/bin/python bench/retrieval_scale.py [--images 100000 1000000] [--queries 30]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import peak_rss_mb  # noqa: E402
from bench.measure import loadavg, result_path, timed  # noqa: E402
from index.bow import BLOCK, BowConfig, InvertedFile, bag_of_words, idf_weights, stop_words  # noqa: E402


def simulate(n_images: int, vocab: int, per_image: int, zipf: float, queries: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    q = 1.0 / np.arange(1, vocab + 1) ** zipf
    q /= q.sum()
    lam = per_image * q
    p = -np.expm1(-lam)  # P(word in an image)
    df_expect = n_images * p
    stop = stop_words(df_expect, n_images, BowConfig().max_df_fraction, BowConfig().min_df_images)
    live = np.flatnonzero(~stop)
    timings: dict = {}
    with timed(timings, "df"):
        # per-block document counts first (idf needs the whole collection's df), postings later,
        # one block at a time, so memory holds one block of raw postings plus the index
        starts = list(range(0, n_images, BLOCK))
        counts = [rng.binomial(min(BLOCK, n_images - lo), p[live]) for lo in starts]
        dfs = np.zeros(vocab, np.int64)
        for cnt in counts:
            dfs[live] += cnt
        idf = idf_weights(dfs, n_images, stop)
    t_gen = timings["df"]["seconds"]

    def blocks():
        for lo, cnt in zip(starts, counts, strict=True):
            nb = min(BLOCK, n_images - lo)
            w = np.repeat(live.astype(np.int32), cnt)  # grouped by word, as the index stores it
            loc = rng.integers(0, nb, len(w), dtype=np.int32)
            tf = np.minimum(1 + rng.poisson(np.repeat(lam[live], cnt)), 255).astype(np.uint8)
            yield w, loc, tf

    with timed(timings, "generate_and_build"):
        ivf = InvertedFile(vocab, "sqrt").fit_blocks(blocks(), np.arange(n_images, dtype=np.int64), idf)
    t_build = timings["generate_and_build"]["seconds"]
    cdf = np.cumsum(q)
    lat, touched = [], []
    # per-query latencies inside one timed loop: its load averages are theirs
    with timed(timings, "queries"):
        for _ in range(queries):
            words = np.minimum(np.searchsorted(cdf, rng.random(per_image)), vocab - 1)
            w, tf = bag_of_words(words)
            t1 = time.perf_counter()
            qw, qv = ivf.weights(w, tf)
            ivf.search(qw, qv, k=100)
            lat.append(time.perf_counter() - t1)
            touched.append(int(sum(int((off[qw.astype(np.int64) + 1] - off[qw.astype(np.int64)]).sum())
                                   for off in ivf.offsets_)))
    n_post = int(sum(len(x) for x in ivf.local_))
    return {"images": n_images, "vocab": vocab, "words_per_image": per_image, "zipf": zipf,
            "stop_words": int(stop.sum()), "postings": n_post,
            "postings_per_image": round(n_post / n_images, 1),
            "index_gb": round(ivf.nbytes / 1e9, 3), "bytes_per_posting": round(ivf.nbytes / max(n_post, 1), 2),
            "df_s": round(t_gen, 1), "generate_and_build_s": round(t_build, 1),
            "query_ms_median": round(1000 * float(np.median(lat)), 1),
            "query_ms_p95": round(1000 * float(np.percentile(lat, 95)), 1),
            "postings_touched_median": int(np.median(touched)),
            "peak_rss_gb": round(peak_rss_mb() / 1024, 2), "timings": timings}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--vocab", type=int, default=2**20)
    ap.add_argument("--words-per-image", type=int, default=2000)
    ap.add_argument("--zipf", type=float, default=1.0)
    ap.add_argument("--queries", type=int, default=30)
    ap.add_argument("--out", default=str(result_path("retrieval_scale")))
    args = ap.parse_args()
    goals = {100_000: (50, None), 1_000_000: (300, 4.0)}
    out = []
    for n in args.images:
        load0 = loadavg()
        r = simulate(n, args.vocab, args.words_per_image, args.zipf, args.queries, seed=n)
        r["loadavg_start"], r["loadavg_end"] = load0, loadavg()
        g = goals.get(n)
        if g:
            r["goal_query_ms"] = g[0]
            r["query_ms_over_goal"] = round(r["query_ms_median"] / g[0], 3)
            if g[1]:
                r["goal_index_gb"] = g[1]
                r["index_gb_over_goal"] = round(r["index_gb"] / g[1], 3)
        print(json.dumps(r), flush=True)
        out.append(r)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
