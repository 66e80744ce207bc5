"""Scale by simulation: a 1M / 6M-photo scene-descriptor database in faiss (IVF-PQ + refinement).

    .venv/bin/python bench/geoloc_scale.py [--sizes 1000000 6000000] [--queries 200] [--dim 128]

im2gps searched 6M photos. Their combined descriptor here (Gist 1,536 + tiny 768 + Lab 784 =
3,088 floats, 12 KB a photo) would take 74 GB at 6M, so the database is first PCA-reduced
(to ``--dim`` = 128) and then product-quantized:

* the PCA spectrum comes from the real Im2GPS3k descriptors (combined embedding of
  ``geoloc.knn``; falls back to a 1/i power law when the data is absent), and we report how
  much of the exact full-dimensional top-120 the PCA keeps on those real photos;
* simulated vectors are a mixture: 20,000 cluster centres plus per-photo scatter, each half
  drawn with the real spectrum (real collections are clumpy: landmarks, cities);
* vectors are generated in chunks of 500k from per-chunk seeds, the index is trained on a
  sample and filled chunk by chunk, and the exact top-120 of every query is accumulated over
  the same chunks, so 6M x 128 float32 (3 GB) is never held at once;
* index: ``IVF{nlist},PQ{m}`` codes with an 8-bit scalar-quantized copy for re-ranking the
  ``k_factor x 120`` best PQ candidates (``Refine(SQ8)``).

Reported per size: build time, index memory (bytes of the serialized index and RSS growth),
single-query latency on one thread (median, p95), and recall of the exact top-120 in the
128-d space.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import faiss
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.measure import loadavg  # noqa: E402

K = 120
CHUNK = 500_000


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def real_spectrum(dim: int) -> tuple[np.ndarray, str]:
    """PCA eigenvalues (dim,) of the real combined embedding, and a note on PCA's recall."""
    db = Path("/tmp/placemine_geoloc_real.duckdb")
    try:
        from geoloc.knn import DescriptorIndex, IndexConfig
        from geoloc.stages import read_geo_database
        from index.store import Store

        if not db.exists():
            raise FileNotFoundError(db)
        store = Store(db, read_only=True)
        gdb = read_geo_database(store, ("gist", "tiny", "lab"))
        store.close()
        di = DescriptorIndex(IndexConfig(kinds=("gist", "tiny", "lab"))).fit(gdb.descriptors)
        x = di.combined(gdb.descriptors)
    except Exception as e:  # noqa: BLE001
        lam = 1.0 / np.arange(1, dim + 1)
        return lam / lam.sum(), f"(real descriptors unavailable: {e}; 1/i spectrum)"
    pca = faiss.PCAMatrix(x.shape[1], dim)
    pca.train(x)
    xr = pca.apply(x)
    lam = np.var(xr, axis=0)
    # how much of the exact full-dimensional top-120 survives the PCA (real photos)
    q = x[:300]
    full = faiss.IndexFlatL2(x.shape[1])
    full.add(x)
    red = faiss.IndexFlatL2(dim)
    red.add(xr)
    _, a = full.search(q, K + 1)
    _, b = red.search(xr[:300], K + 1)
    rec = np.mean([len(set(a[i, 1:]) & set(b[i, 1:])) / K for i in range(len(q))])
    tot = np.var(x, axis=0).sum()
    return lam / lam.sum(), (f"real Im2GPS3k combined descriptors: {x.shape[1]} -> {dim} dims by PCA keeps "
                             f"{100 * lam.sum() / tot:.1f} % of the variance and {100 * rec:.1f} % of the exact "
                             f"top-{K} (300 queries, {len(x)} photos)")


class Simulator:
    """Clumpy Gaussian vectors with a given spectrum, generated chunk by chunk from seeds."""

    def __init__(self, lam: np.ndarray, n_centres: int = 20_000, seed: int = 0):
        self.sd = np.sqrt(lam / 2).astype(np.float32)
        rng = np.random.default_rng(seed)
        self.centres = (rng.standard_normal((n_centres, len(lam)), dtype=np.float32) * self.sd)
        self.seed = seed

    def chunk(self, i: int, n: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, 1, i])
        c = self.centres[rng.integers(0, len(self.centres), n)]
        return c + rng.standard_normal((n, len(self.sd)), dtype=np.float32) * self.sd

    def queries(self, n: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, 2])
        c = self.centres[rng.integers(0, len(self.centres), n)]
        return c + rng.standard_normal((n, len(self.sd)), dtype=np.float32) * self.sd


def run(n: int, sim: Simulator, nq: int, nlist: int, m: int, k_factor: int, nprobes: list[int]) -> None:
    dim = len(sim.sd)
    q = sim.queries(nq)
    r0 = rss_mb()
    load0 = loadavg()
    t0 = time.perf_counter()
    index = faiss.index_factory(dim, f"IVF{nlist},PQ{m},Refine(SQ8)")
    ivf = faiss.downcast_index(faiss.extract_index_ivf(index))
    ivf.do_polysemous_training = False   # factory default; costs time, unused here
    train = sim.chunk(10_000, min(n, max(100_000, 40 * nlist)))
    index.train(train)
    del train
    t_train = time.perf_counter() - t0
    heap = faiss.ResultHeap(nq, K)
    t_add = t_exact = 0.0
    for ci, s in enumerate(range(0, n, CHUNK)):
        x = sim.chunk(ci, min(CHUNK, n - s))
        t1 = time.perf_counter()
        index.add(x)
        t_add += time.perf_counter() - t1
        t1 = time.perf_counter()
        d, i = faiss.knn(q, x, K)
        heap.add_result(d, i + s)
        t_exact += time.perf_counter() - t1
        del x
    heap.finalize()
    exact = heap.I
    build = time.perf_counter() - t0 - t_exact
    mem_mb = faiss.serialize_index(index).nbytes / 1e6
    rss = rss_mb() - r0
    print(f"\n{n:,} vectors x {dim} dims: IVF{nlist},PQ{m},Refine(SQ8); build {build:.0f} s "
          f"(train {t_train:.0f} s, add {t_add:.0f} s); exact top-{K} of {nq} queries {t_exact:.0f} s; "
          f"load average {load0} -> {loadavg()}")
    print(f"  index {mem_mb:,.0f} MB serialized, process RSS +{rss:,.0f} MB "
          f"(raw float32 would be {n * dim * 4 / 1e9:.2f} GB)")
    print(f"  {'nprobe':>6} {'k_factor':>8} {'recall@120':>11} {'ms/query p50':>13} {'p95':>7} {'batched ms/q':>13}"
          f"  load average (1 min) start -> end")
    faiss.omp_set_num_threads(1)
    load0 = loadavg()
    for nprobe in nprobes:
        ivf.nprobe = nprobe
        faiss.downcast_index(index).k_factor = k_factor
        lat = []
        found = np.empty((nq, K), np.int64)
        l0 = loadavg()
        for j in range(nq):
            t1 = time.perf_counter()
            _, ii = index.search(q[j:j + 1], K)
            lat.append(time.perf_counter() - t1)
            found[j] = ii[0]
        faiss.omp_set_num_threads(2)
        t1 = time.perf_counter()
        index.search(q, K)
        batched = (time.perf_counter() - t1) / nq
        faiss.omp_set_num_threads(1)
        rec = np.mean([len(set(exact[j]) & set(found[j])) / K for j in range(nq)])
        print(f"  {nprobe:6d} {k_factor:8d} {rec:11.3f} {1000 * np.median(lat):13.2f} "
              f"{1000 * np.percentile(lat, 95):7.2f} {1000 * batched:13.2f}  {l0[0]} -> {loadavg()[0]}")
    print(f"  searches: load average {load0} -> {loadavg()}")
    faiss.omp_set_num_threads(2)
    del index


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 6_000_000])
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--dim", type=int, default=128)
    ap.add_argument("--nlist", type=int, default=4096)
    ap.add_argument("--m", type=int, default=32)
    ap.add_argument("--k-factor", type=int, default=4)
    ap.add_argument("--nprobe", type=int, nargs="+", default=[16, 32, 64])
    args = ap.parse_args()
    faiss.omp_set_num_threads(2)
    lam, note = real_spectrum(args.dim)
    print(note)
    sim = Simulator(lam * args.dim)
    for n in args.sizes:
        run(n, sim, args.queries, args.nlist, args.m, args.k_factor, args.nprobe)


if __name__ == "__main__":
    main()
