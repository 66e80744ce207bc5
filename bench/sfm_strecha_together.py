"""Strecha's scenes mapped one at a time and together: where camera-centre error goes.

Issue 38 item 4: on a courtyard's two facades mapped together, placemine's median camera-centre
error on the second facade was 9 % above pycolmap's. The courtyard is not in ``../shared/data``;
Strecha's fountain-P11 and Herz-Jesus-P8 are (ground-truth cameras). This maps them

- ``separate``: each scene in a folder of its own;
- ``together``: both scenes in one folder (one collection, one run of every stage),

with placemine and with pycolmap's own pipeline (extract, exhaustive match, incremental
mapping) in the same run, and scores each scene's photos in the model that holds most of them:
median / max camera-centre error after a similarity alignment to the ground truth (per scene),
median focal error against the ground-truth K, photos registered, models that mix the scenes.

placemine variants, from one extraction and matching per layout (reconstruct again, redo):
``auto`` (the default; these photos carry no EXIF, so a camera and a focal length per photo),
``single`` (one camera per image size: the Strecha scenes were shot by one camera),
``no_final_ba`` (diagnostic: placemine's bundle adjustment after the mapper's own is skipped),
``no_relax`` (the relaxed retry off), ``no_split`` (components mapped whole), ``exif_focal``
(no focal prior from the vanishing points: these photos have no EXIF, so no prior at all, as
pycolmap), ``single_exif_focal`` (both).
pycolmap: its camera modes ``auto`` (its default) and ``single``, each extracted and matched
once and mapped with ``min_model_size`` 3 (its default, 10, would drop the 8-photo
Herz-Jesus-P8 when it is not the first model: reported as ``registered_default_min_model_size``).

Photos are read at ``--max-image-size`` (1024 by default, downscaled from the stored 1536 to
spare the shared CPU; both pipelines the same). Errors are in the ground truth's units (m).

    .venv/bin/python bench/sfm_strecha_together.py [--max-image-size 1024] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from colmap_reference import map_database, reference_pipeline  # noqa: E402
from measure import ratio, result_path, run_finished, run_started, timed  # noqa: E402
from sfm_common import (  # noqa: E402
    centre_errors,
    models_of,
    read_strecha_centres,
    read_strecha_focals,
    run_placemine,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "strecha"
SCENES = ("fountain-P11", "Herz-Jesus-P8")
PLACEMINE_VARIANTS = {
    "auto": {},
    "single": {"camera_sharing": "single"},
    "no_final_ba": {"_final_ba": False},
    "no_relax": {"relax_init": False},
    "no_split": {"split_components": False},
    "exif_focal": {"focal_prior": "exif"},
    "single_exif_focal": {"camera_sharing": "single", "focal_prior": "exif"},
}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def placemine_variants(db: Path, photos: Path, max_image_size: int, variants: dict[str, dict]) -> dict:
    """One extraction and exhaustive matching, then ``reconstruct`` once per variant (redo).

    ``_final_ba: False`` skips placemine's bundle adjustment after the mapper's
    (:func:`sfm.colmap.filter_model` still filters), for this diagnosis only. Every stage runs
    in this process (``workers=1``) so that its CPU time is this process' (and the patch holds).
    """
    from index.store import Store
    from sfm import colmap
    from sfm.reconstruct import ReconstructConfig, run_reconstruct

    out: dict = {}
    c0 = _cpu_s()
    first = True
    for name, kw in variants.items():
        recon = {k: v for k, v in kw.items() if not k.startswith("_")}
        real_ba = colmap.bundle_adjust
        if kw.get("_final_ba") is False:
            colmap.bundle_adjust = lambda rec, refine_focal=True: None
        try:
            t: dict = {}
            with timed(t, "s"):
                if first:
                    res = run_placemine(db, photos, max_image_size, True, 1, **recon)
                    models = res["models"]
                else:
                    store = Store(db)
                    try:
                        run_reconstruct(store, ReconstructConfig(**recon), workers=1, redo=True)
                        models = models_of(store)
                    finally:
                        store.close()
        finally:
            colmap.bundle_adjust = real_ba
        out[name] = {"models": models, "seconds": t["s"]["seconds"],
                     "stage_seconds": res["seconds"] if first else None, "cpu_s": round(_cpu_s() - c0, 1)}
        c0, first = _cpu_s(), False
    return out


def pycolmap_variant(photos: Path, work: Path, max_image_size: int, camera_mode: str) -> dict:
    """pycolmap's pipeline (``min_model_size`` 3), and the same database mapped at its default."""
    c0 = _cpu_s()
    ref = reference_pipeline(photos, work, max_image_size, 3, camera_mode=camera_mode)
    default = map_database(work / "database.db", photos, work / "sparse-default")
    return {"models": ref["models"], "seconds": round(sum(ref["seconds"].values()), 1),
            "cpu_s": round(_cpu_s() - c0, 1), "verified_pairs": ref["verified_pairs"],
            "default_min_model_size": [len(m["names"]) for m in default]}


def score(models: list[dict], scenes: tuple[str, ...], gt: dict, focal_gt: dict) -> dict:
    """Per scene: its photos in the model holding most of them, their centre and focal errors."""
    out: dict = {"models": len(models),
                 "models_mixing_scenes": sum(len({n.split("/")[0] for n in m["names"]}) > 1 for m in models)}
    for scene in scenes:
        best, best_n = None, 0
        for m in models:
            n = sum(x.split("/")[0] == scene for x in m["names"])
            if n > best_n:
                best, best_n = m, n
        row: dict = {"photos": len(gt[scene]), "registered": best_n,
                     "models_with_scene": sum(any(x.split("/")[0] == scene for x in m["names"]) for m in models)}
        if best is not None and best_n >= 3:
            keep = [k for k, x in enumerate(best["names"]) if x.split("/")[0] == scene]
            names = [best["names"][k].split("/", 1)[1] for k in keep]
            err = centre_errors(names, best["centres"][keep], gt[scene])
            f = best["focal_px"][keep]
            fgt = np.array([focal_gt[scene][n] for n in names])
            row.update({"median_centre_err_mm": round(float(np.median(err)) * 1000, 3),
                        "max_centre_err_mm": round(float(np.max(err)) * 1000, 3),
                        "median_focal_err_pct": round(float(np.median(np.abs(f / fgt - 1))) * 100, 3),
                        "cameras": best["n_cameras"], "model_photos": len(best["names"]),
                        "mean_reproj_error_px": round(best["mean_reproj_error_px"], 4)})
        out[scene] = row
    return out


def link(work: Path, layout: str) -> list[tuple[Path, tuple[str, ...]]]:
    """Folders of symlinks (``<scene>/<file>``, so image names are alike in both layouts)."""
    groups = [(s,) for s in SCENES] if layout == "separate" else [SCENES]
    out = []
    for g in groups:
        root = work / layout / "_".join(g)
        for scene in g:
            (root / scene).mkdir(parents=True, exist_ok=True)
            for p in sorted((DATA / scene / "images").iterdir()):
                (root / scene / p.name).symlink_to(p.resolve())
        out.append((root, g))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-image-size", type=int, default=1024)
    ap.add_argument("--layouts", nargs="*", default=["separate", "together"])
    ap.add_argument("--variants", nargs="*", default=list(PLACEMINE_VARIANTS))
    ap.add_argument("--camera-modes", nargs="*", default=["auto", "single"], help="pycolmap's camera modes")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    report = run_started()
    report["max_image_size"] = args.max_image_size
    gt = {s: read_strecha_centres(DATA / s / "gt_cameras") for s in SCENES}
    focal_gt = {s: read_strecha_focals(DATA / s / "gt_cameras") for s in SCENES}
    variants = {k: PLACEMINE_VARIANTS[k] for k in args.variants}
    spawn = mp.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="register-strecha-") as tmp:
        for layout in args.layouts:
            rows: dict = {}
            for root, scenes in link(Path(tmp), layout):
                # each pipeline in a fresh spawned process (pycolmap's threads and forked pools)
                with ProcessPoolExecutor(1, mp_context=spawn) as pool:
                    pm = pool.submit(placemine_variants, Path(tmp) / f"{root.name}.duckdb", root,
                                     args.max_image_size, variants).result()
                for name, res in pm.items():
                    rows.setdefault(f"placemine {name}", []).append(
                        (score(res["models"], scenes, gt, focal_gt), res["seconds"], res["cpu_s"]))
                for mode in args.camera_modes:
                    with ProcessPoolExecutor(1, mp_context=spawn) as pool:
                        ref = pool.submit(pycolmap_variant, root, Path(tmp) / f"colmap-{root.name}-{mode}",
                                          args.max_image_size, mode).result()
                    sc = score(ref["models"], scenes, gt, focal_gt)
                    sc["registered_default_min_model_size"] = ref["default_min_model_size"]
                    rows.setdefault(f"pycolmap {mode}", []).append((sc, ref["seconds"], ref["cpu_s"]))
            out: dict = {}
            for name, parts in rows.items():
                merged: dict = {"seconds": round(sum(p[1] for p in parts), 1),
                                "cpu_s": round(sum(p[2] for p in parts), 1),
                                "models": sum(p[0]["models"] for p in parts),
                                "models_mixing_scenes": sum(p[0]["models_mixing_scenes"] for p in parts)}
                for sc, _, _ in parts:
                    merged.update({k: v for k, v in sc.items() if k in SCENES})
                    if "registered_default_min_model_size" in sc:
                        merged.setdefault("registered_default_min_model_size", []).append(
                            sc["registered_default_min_model_size"])
                out[name] = merged
            for scene in SCENES:  # same run, same photos: ratios against pycolmap's default mode
                a = out.get("placemine auto", {}).get(scene, {}).get("median_centre_err_mm")
                b = out.get("pycolmap auto", {}).get(scene, {}).get("median_centre_err_mm")
                out.setdefault("ratios", {})[f"{scene} median_err placemine auto / pycolmap auto"] = ratio(a, b)
            report[layout] = out
            print(json.dumps({layout: out}, indent=1), flush=True)
    run_finished(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
