"""`placemine explore` on the 226-photo real mixed collection, and its pages in headless Chromium.

Goals (issue 11): explore < 30 s; each page loads (navigation to every figure drawn) < 5 s with
the network off. Needs the database bench/sfm_mixed.py --keep leaves in /work/cache/mixed (or
--db); copies it first (explore only reads, but the copy keeps the cache untouched by locks).
Prints one JSON document: seconds, load averages at start and end, pages, page load seconds,
console errors and network requests per page; screenshots go to --out/screens.

    python bench/explore_mixed.py [--db /work/cache/mixed/pm.duckdb] [--out bench/out/explore_mixed]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import timed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default="/work/cache/mixed/pm.duckdb")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "explore_mixed"))
    ap.add_argument("--pages", type=int, default=0, help="model pages to load in the browser (0: all)")
    ap.add_argument("--notebooks", action="store_true",
                    help="also time each notebook building its own synthetic collection")
    args = ap.parse_args()
    if not Path(args.db).is_file():
        print(f"explore_mixed: skipped, no database at {args.db} (run bench/sfm_mixed.py --keep first)")
        return
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    work = Path(tempfile.mkdtemp(prefix="explore-mixed-"))
    db = work / "pm.duckdb"
    shutil.copyfile(args.db, db)
    if Path(args.db + ".wal").is_file():
        shutil.copyfile(args.db + ".wal", str(db) + ".wal")
    site = out / "site"
    report: dict = {"db": args.db, "load_start": os.getloadavg()}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    import resource

    timings: dict = {}
    report["timings"] = timings  # every timing with its load average at the start and the end
    with timed(timings, "explore"):
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = subprocess.run([sys.executable, "-m", "placemine", "explore", str(site), "--db", str(db), "--json"],
                           capture_output=True, text=True, env=env)
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    report["explore_seconds"] = round(timings["explore"]["seconds"], 2)
    report["explore_cpu_seconds"] = round(c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime, 2)
    if r.returncode != 0:
        sys.exit(f"placemine explore failed: {r.stderr.strip()}")
    report["explore"] = json.loads(r.stdout)
    report["load_after_explore"] = os.getloadavg()

    from placemine.explore.browser import Chromium, find_chromium

    if find_chromium() is None:
        report["browser"] = "no chromium: page loads not measured"
    else:
        pages = ["index.html"] + sorted((p.name for p in site.glob("model_*.html")),
                                        key=lambda n: int(n.split("_")[1].split(".")[0]))
        if args.pages:
            pages = pages[:args.pages + 1]
        shots = out / "screens"
        shots.mkdir()
        loads = {}
        with timed(timings, "page_loads"), Chromium(width=1400, height=1000, timeout_s=120) as browser:
            for name in pages:
                cpu0 = browser.cpu_seconds()
                page, seconds = browser.open_offline((site / name).as_uri(), "window.placemineReady === true")
                cpu = browser.cpu_seconds() - cpu0 if cpu0 is not None else None
                loads[name] = {"seconds": round(seconds, 2), "cpu_seconds": None if cpu is None else round(cpu, 2),
                               "console_errors": page.console_errors(),
                               "network_requests": page.network_requests()}
                page.screenshot(shots / (name.replace(".html", ".png")))
        report["page_load_seconds"] = {k: v["seconds"] for k, v in loads.items()}
        report["page_load_max_seconds"] = max(v["seconds"] for v in loads.values())
        report["page_load_median_seconds"] = sorted(v["seconds"] for v in loads.values())[len(loads) // 2]
        # Browser CPU per page (all its processes): what the load would take on an idle machine
        # at most, whatever the other processes on this one do.
        report["page_load_cpu_seconds"] = {k: v["cpu_seconds"] for k, v in loads.items()}
        cpus = sorted(v["cpu_seconds"] for v in loads.values() if v["cpu_seconds"] is not None)
        if cpus:
            report["page_load_cpu_max_seconds"] = cpus[-1]
            report["page_load_cpu_median_seconds"] = cpus[len(cpus) // 2]
        report["console_errors"] = {k: v["console_errors"] for k, v in loads.items() if v["console_errors"]}
        report["network_requests"] = {k: v["network_requests"] for k, v in loads.items() if v["network_requests"]}
    report["size_mb"] = round(sum(p.stat().st_size for p in site.rglob("*") if p.is_file()) / 1e6, 1)
    if args.notebooks:
        import nbformat
        from nbclient import NotebookClient

        env_db = os.environ.pop("PLACEMINE_DB", None)
        nb_times = {}
        for nbp in sorted((ROOT / "notebooks").glob("*.ipynb")):
            nb = nbformat.read(nbp, as_version=4)
            with timed(timings, f"notebook {nbp.stem}"):
                NotebookClient(nb, timeout=600, kernel_name="python3",
                               resources={"metadata": {"path": str(nbp.parent)}}).execute()
            nb_times[nbp.stem] = round(timings[f"notebook {nbp.stem}"]["seconds"], 1)
        if env_db:
            os.environ["PLACEMINE_DB"] = env_db
        report["notebook_seconds_own_collection"] = nb_times
    report["load_end"] = os.getloadavg()
    shutil.rmtree(work, ignore_errors=True)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
