"""Small collections: when does a vocabulary + retrieval pay for itself against exhaustive matching?

For collections of N photos (synthetic places, 640x480) this measures, in one run on the same
photos:

- the vocabulary + retrieval cost (``placemine vocab`` + ``placemine retrieve`` defaults),
- the candidate pairs retrieval keeps (``P_r``) against all ``P_e = N (N - 1) / 2``,
- the matching cost per pair ``t_pair`` (``placemine match`` on a random sample of the
  exhaustive pairs, ``--sample`` of them),

and prints the balance ``saved = (P_e - P_r) * t_pair - (vocab + retrieve)``: retrieval is worth
it where ``saved > 0``. ``placemine index`` matches exhaustively (no vocabulary) at N <= 41
(``index.search.SMALL_COLLECTION_PHOTOS``).

    python bench/small_collections.py [--sizes 24,41,60,90] [--workers 2] [--sample 120]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import result_path, timed  # noqa: E402


def one_size(n: int, work: Path, workers: int, sample: int, seed: int) -> dict:
    from index.features import ExtractConfig, run_extract
    from index.ingest import run_ingest
    from index.pairs import PairsConfig, run_retrieve
    from index.store import Store
    from index.vocab import run_vocab
    from index.vocab_settings import VocabConfig
    from placemine.synth import SynthConfig, generate
    from sfm.match import MatchConfig, run_match

    per_place = 12
    places = max(1, (n - 2) // per_place)
    photos = work / f"n{n}"
    generate(photos, SynthConfig(places=places, per_place=per_place, regions=2,
                                 distractors=n - places * per_place, width=640, height=480, seed=seed),
             workers=workers)
    db = work / f"n{n}.duckdb"
    with Store(db) as s:
        run_ingest(s, photos, workers=workers)
        run_extract(s, ExtractConfig(), workers=workers, progress=False)
        n_img = s.count("features")
    # exhaustive copy: the per-pair cost on a sample of all pairs
    ex_db = work / f"n{n}_ex.duckdb"
    shutil.copy(db, ex_db)
    with Store(ex_db) as s:
        run_retrieve(s, PairsConfig(mode="exhaustive"), progress=False)
        p_e = s.count("candidate_pairs")
        rng = np.random.default_rng(seed)
        keep = sorted(rng.choice(p_e, size=min(sample, p_e), replace=False).tolist())
        s.con.execute("CREATE TEMP TABLE keep AS SELECT * FROM (SELECT row_number() OVER "
                      "(ORDER BY image_id_a, image_id_b) - 1 AS r, image_id_a, image_id_b FROM "
                      "candidate_pairs) WHERE list_contains(?::BIGINT[], r)", [keep])
        s.con.execute("DELETE FROM candidate_pairs c WHERE NOT EXISTS (SELECT 1 FROM keep k "
                      "WHERE k.image_id_a = c.image_id_a AND k.image_id_b = c.image_id_b)")
        timings: dict = {}
        with timed(timings, "match_sample"):
            mc = run_match(s, MatchConfig(), workers=workers, progress=False)
    t_pair = timings["match_sample"]["seconds"] / max(1, mc["pairs"])
    with Store(db) as s:
        with timed(timings, "vocab"):
            vc = run_vocab(s, VocabConfig(), progress=False)
        with timed(timings, "retrieve"):
            rc = run_retrieve(s, PairsConfig(), progress=False)
        p_r = s.count("candidate_pairs")
    t_vocab, t_retrieve = timings["vocab"]["seconds"], timings["retrieve"]["seconds"]
    saved = (p_e - p_r) * t_pair - (t_vocab + t_retrieve)
    return {"photos": n_img, "pairs_exhaustive": p_e, "pairs_retrieval": p_r,
            "pairs_pruned": p_e - p_r, "vocab_s": round(t_vocab, 2), "retrieve_s": round(t_retrieve, 2),
            "n_words": vc["n_words"], "match_sample_pairs": mc["pairs"],
            "match_s_per_pair": round(t_pair, 4), "matching_saved_s": round((p_e - p_r) * t_pair, 1),
            "net_saved_s": round(saved, 1), "retrieval_pays": bool(saved > 0),
            "retrieve_counts": {k: rc[k] for k in ("pairs", "pairs_per_image") if k in rc},
            "timings": timings}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="24,41,60,90")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sample", type=int, default=120, help="exhaustive pairs matched to time a pair")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(result_path(__file__)))
    args = ap.parse_args()
    load0 = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory(prefix="pm_small_") as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            r = one_size(n, Path(tmp), args.workers, args.sample, args.seed)
            rows.append(r)
            print(f"N={r['photos']:>4}: pairs {r['pairs_retrieval']:>5} of {r['pairs_exhaustive']:>5} "
                  f"({r['pairs_pruned']} pruned); vocab {r['vocab_s']:.1f} s + retrieve {r['retrieve_s']:.1f} s "
                  f"({r['n_words']} words); match {r['match_s_per_pair'] * 1000:.0f} ms/pair -> pruning "
                  f"saves {r['matching_saved_s']:.1f} s, net {r['net_saved_s']:+.1f} s", flush=True)
    load1 = os.getloadavg()
    print(f"load average at start {load0[0]:.2f}, at end {load1[0]:.2f}; workers {args.workers}")
    Path(args.out).write_text(json.dumps({"rows": rows, "load_start": load0, "load_end": load1,
                                          "workers": args.workers}, indent=2))


if __name__ == "__main__":
    main()
