"""The headline figures of the benchmarks, each ratio from one run: the last step of ``make bench``.

Reads the JSON every benchmark wrote (``bench/results/``, one current result per benchmark; older
runs are in git history) and prints, per headline, both figures and their ratio
-- only where both were measured in the same run of that benchmark on the same photos. A
benchmark whose anchor was not measured in its run (``sfm_mixed.py`` without
``--with-pycolmap``) gets its own figure and the anchor's labelled "cached, other run", and
no ratio. With ``--since`` (``make bench`` passes its start time) a JSON written before it is
flagged as an earlier run: its figures are shown, but they are not this ``make bench``'s.

The README and ``bench/README.md`` quote headline figures from this output only.

    .venv/bin/python bench/summary.py [--since EPOCH_SECONDS] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import CACHED_LABEL, RESULTS, ratio  # noqa: E402

BENCH = Path(__file__).resolve().parent


def _headline(name: str, placemine, anchor, r, unit: str = "", note: str = "") -> dict:
    return {"headline": name, "placemine": placemine, "anchor": anchor, "ratio": r, "unit": unit, "note": note}


def _sfm_mixed(d: dict) -> list[dict]:
    pm, ref = d.get("placemine"), d.get("pycolmap")
    if pm is None:
        return []
    what = f"mixed {d.get('photos', '?')}"
    if d.get("labels", "all") != "all":
        what += f" (quick check, labels {d['labels']}: not the benchmark)"
    if ref is not None and ref.get("source") == "measured in this run":
        return [
            _headline(f"{what}: index time, placemine / pycolmap exhaustive", pm["seconds"], ref["seconds"],
                      ratio(pm["seconds"], ref["seconds"]), "s"),
            _headline(f"{what}: photos registered, placemine / pycolmap", pm["registered"], ref["registered"],
                      ratio(pm["registered"], ref["registered"])),
            _headline(f"{what}: mean reprojection error, placemine / pycolmap", pm["mean_reproj_error_px"],
                      ref["mean_reproj_error_px"], ratio(pm["mean_reproj_error_px"], ref["mean_reproj_error_px"]),
                      "px"),
        ]
    cached = list(d.get("pycolmap_cached") or [])
    if ref is not None:  # an older layout: the cached anchor under "pycolmap"
        cached.append({"label": CACHED_LABEL, "source": ref.get("source", "?"), **ref})
    note = "; ".join(f"{c['label']}: {c.get('seconds')} s, {c.get('registered')} registered ({c['source']})"
                     for c in cached)
    return [_headline(f"{what}: index time (pycolmap not run here: no ratio)", pm["seconds"], None, None, "s",
                      note),
            _headline(f"{what}: photos registered (pycolmap not run here: no ratio)", pm["registered"], None,
                      None, "", f"{pm['models']} models, {pm['models_mixing_places']} mixing places")]


def _sfm_strecha(d: dict) -> list[dict]:
    out = []
    for scene, row in d.items():
        if not isinstance(row, dict) or "placemine" not in row:
            continue
        a, b = row["placemine"], row.get("pycolmap")
        if b is None:
            out.append(_headline(f"{scene}: median camera-centre error (pycolmap not run: no ratio)",
                                 a["median_centre_err_mm"], None, None, "mm"))
            continue
        out.append(_headline(f"{scene}: median camera-centre error, placemine / pycolmap",
                             a["median_centre_err_mm"], b["median_centre_err_mm"],
                             ratio(a["median_centre_err_mm"], b["median_centre_err_mm"]), "mm"))
        out.append(_headline(f"{scene}: wall time, placemine / pycolmap", a["seconds"], b["seconds"],
                             ratio(a["seconds"], b["seconds"]), "s"))
    return out


def _sfm_small_sets(d: dict) -> list[dict]:
    out = []
    for split in ("tune", "report"):
        row = d.get(split)
        if not isinstance(row, dict):
            continue
        a, b = row.get("placemine default", {}), row.get("pycolmap", {})
        b3 = row.get("pycolmap min_model_size=3", {})
        out.append(_headline(f"small sets ({split}, {row['photos']} photos): sets with >= {d.get('bar', 5)} photos "
                             f"in one model, placemine / pycolmap", a.get("sets_at_bar"), b.get("sets_at_bar"),
                             ratio(a.get("sets_at_bar"), b.get("sets_at_bar")), f"of {a.get('n_sets')}",
                             f"pycolmap at min_model_size 3: {b3.get('sets_at_bar')}; models mixing sets: "
                             f"placemine {a.get('models_mixing_sets')}, pycolmap {b.get('models_mixing_sets')}"))
    return out


def _sfm_strecha_together(d: dict) -> list[dict]:
    out = []
    for layout in ("separate", "together"):
        row = d.get(layout)
        if not isinstance(row, dict):
            continue
        for scene in ("fountain-P11", "Herz-Jesus-P8"):
            a = row.get("placemine auto", {}).get(scene, {}).get("median_centre_err_mm")
            b = row.get("pycolmap auto", {}).get(scene, {}).get("median_centre_err_mm")
            out.append(_headline(f"Strecha {scene} mapped {layout}: median camera-centre error, placemine / pycolmap",
                                 a, b, ratio(a, b), "mm", f"{d.get('max_image_size')} px"))
    return out


def _anchor62(d: dict) -> list[dict]:
    a, b = d["placemine_build"], d["pycolmap_default"]
    return [_headline("62 photos: vocabulary + index build, placemine / pycolmap VisualIndex (default options)",
                      a["vocab_plus_index_seconds"], b["build_seconds"],
                      ratio(a["vocab_plus_index_seconds"], b["build_seconds"], 4), "s"),
            _headline("62 photos: mAP, placemine / pycolmap VisualIndex", d["placemine_spatial"]["mAP"], b["mAP"],
                      ratio(d["placemine_spatial"]["mAP"], b["mAP"]))]


def _colmap_anchor(d: dict) -> list[dict]:
    a, b = d["placemine_spatial"], d["pycolmap_vocab_tree"]
    return [_headline("mixed 226: mAP, placemine (spatial re-rank) / pycolmap vocab tree (reduced options)",
                      a["mAP"], b["mAP"], ratio(a["mAP"], b["mAP"]))]


def _pruning(label: str) -> Callable[[dict], list[dict]]:
    def f(d: dict) -> list[dict]:
        rows = [r for r in d.get("recall", []) if r.get("new_default")]
        return [_headline(f"{label}: verified-pair recall of the default graph (vs exhaustive, same run)",
                          r["recall"], None, None, "", f"{r['pairs_per_image']} pairs / photo; 95 % lower bound "
                          f"{r.get('recall_lower_95')}") for r in rows[:1]]
    return f


def _dask(d: dict) -> list[dict]:
    runs = d.get("runs") or {}
    if not {"dask_1_workers", "dask_2_workers", "process_pool_2"} <= set(runs):
        return []
    n = d.get("photos", {})
    what = f"{n.get('places')}x{n.get('per_place')} synthetic"
    note = f"same rows in every table: {d.get('same_rows')}"
    return [_headline(f"{what}: index, Dask 1 worker / 2 workers (speed-up)", runs["dask_1_workers"]["seconds"],
                      runs["dask_2_workers"]["seconds"], d.get("speedup_dask_2_over_1_workers"), "s", note),
            _headline(f"{what}: index, Dask 2 workers / process pool", runs["dask_2_workers"]["seconds"],
                      runs["process_pool_2"]["seconds"], d.get("dask_2_workers_over_process_pool_wall"), "s")]


def _summarize_synth(d: dict) -> list[dict]:
    ev, lm = d["eval"], d["eval"]["geo_purity"]["landmark"]
    c = d["config"]
    return [_headline(f"synthetic {c['places']} x {c['per_place']}, --viewpoints {c['viewpoints']}: median ARI "
                      "of view clusters vs viewpoints (goal >= 0.8)", ev["ari_median"], None, None),
            _headline("  share of places whose viewpoints of >= 10 % all got a canonical view (goal >= 0.9)",
                      ev["coverage"], None, None),
            _headline("  landmark-scale GPS cluster purity vs places (goal >= 0.95)", lm["purity"], None, None),
            _headline("  summarize share of placemine index, same run", d["stage_seconds"].get("summarize", 0)
                      / d["index_seconds"], None, None)]


def _summarize_mixed(d: dict) -> list[dict]:
    one = d["entries_per_place"]
    # the index time of the summarized build is another run's: shown, never divided into
    idx = (f"; placemine index of that build {d['index_seconds']} s ({CACHED_LABEL}: {d['index_report']}), "
           "no share") if d.get("index_seconds") else ""
    return [_headline("mixed 226: places of >= 5 photos with exactly one summary entry", sum(v == 1 for v in
                      one.values()), None, None, "", f"of {len(one)}; {len(d['mixing'])} entries mixing places"),
            _headline("mixed 226: summarize seconds (wall)", d["summarize_seconds"], None, None, "s",
                      f"{d['summarize_cpu_seconds']:.2f} s CPU{idx}")]


def _summarize_speed(d: dict) -> list[dict]:
    import statistics

    return [_headline(f"summarize, one {d['config']['photos']}-photo place: CPU seconds (goal <= 2 s)",
                      statistics.median(d["cpu_seconds"]), None, None, "s",
                      f"wall {statistics.median(d['seconds']):.2f} s")]


def _sfm_mixed_pycolmap(d: dict) -> list[dict]:
    p = d["pycolmap"]
    return [_headline(f"mixed {d.get('photos', '?')}: pycolmap exhaustive pipeline alone (the anchor sfm_mixed.json "
                      "shows as cached; no ratio)", p["seconds"], None, None, "s",
                      f"{p['registered']} photos registered in {p['models']} models; the run's load: its 'note'")]


def _sfm_synth(d: dict) -> list[dict]:
    return [_headline(f"synthetic {d['photos']} photos, {d['places']} places: place photos registered",
                      d["registered_place_photos"], None, None, "",
                      f"{d['models']} models, {d['models_mixing_places']} mixing places; median rotation error "
                      f"{d['rot_err_deg']['median']:.3g} deg, position {d['pos_err_m']['median']:.3g} m"),
            _headline("  pairs matched / all pairs (same run)", d["pairs_matched"], d["pairs_exhaustive"],
                      ratio(d["pairs_matched"], d["pairs_exhaustive"], 4), "",
                      f"{d['pairs_verified']} verified")]


def _sfm_match_speed(d: dict) -> list[dict]:
    m = d["matchers"]
    return [_headline(f"{d['pairs']} real pairs: CPU seconds per pair, previous matcher / ivf (default)",
                      m["old"]["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"],
                      ratio(m["old"]["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"], 2), "s"),
            _headline("  verified pairs, ivf / previous matcher", m["ivf"]["verified"], m["old"]["verified"],
                      ratio(m["ivf"]["verified"], m["old"]["verified"]))] + [
        _headline(f"  inverted file {k[4:]} (descriptors per list x lists probed) / default: CPU per pair",
                  v["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"],
                  ratio(v["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"]), "s",
                  f"verified {v['verified']} vs {m['ivf']['verified']}")
        for k, v in m.items() if k.startswith("ivf_") and k != "ivf_faiss"] + ([
        _headline("  faiss's IVF scanner, per-group preparation (the matcher before) / ivf: CPU per pair",
                  m["ivf_faiss"]["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"],
                  ratio(m["ivf_faiss"]["cpu_s_per_pair"], m["ivf"]["cpu_s_per_pair"]), "s",
                  f"verified {m['ivf']['verified']} vs {m['ivf_faiss']['verified']}, inliers "
                  f"{m['ivf']['inliers_of_verified']} vs {m['ivf_faiss']['inliers_of_verified']}")]
        if "ivf_faiss" in m else [])


def _match_group_ab(d: dict) -> list[dict]:
    mean = d["cpu_s_per_pair_mean"]
    feats = d["runs"]["now"][0]["features_per_photo"] if d["runs"]["now"] else "?"
    return [_headline(f"match task, {d['pairs']} pairs of {d['db']} ({feats} features per photo): CPU per pair, "
                      f"before ({d['before']}) / now", mean["before"], mean["now"],
                      ratio(mean["before"], mean["now"]), "s",
                      f"same verified pairs, inliers and putatives in every run: {d['same_results']}")]


def _match_screen(d: dict) -> list[dict]:
    out, base = [], f"{d['base']:g}"
    setting = d.get("setting", "screen_trials_multiplier")
    name = ("screen trial cap x{m} / x{b}" if setting == "screen_trials_multiplier"
            else setting + " {m} / {b}")
    syn = d.get("synthetic", {}).get("runs", {})
    for part in ("real", "validation"):
        runs = d.get(part, {}).get("runs", {})
        for m, r in runs.items():
            if m != base:
                out.append(_headline(f"{name.format(m=m, b=base)}: CPU per {part} pair ({d[part]['pairs']} pairs)",
                                     r["cpu_s_per_pair"], runs[base]["cpu_s_per_pair"], r.get("cpu_ratio_to_base"),
                                     "s", f"verified {r['verified']} vs {runs[base]['verified']}; verify alone "
                                     f"{r['split_cpu_s_per_pair']['verify']} vs "
                                     f"{runs[base]['split_cpu_s_per_pair']['verify']} s"))
    for m, r in syn.items():
        if m != base:
            out.append(_headline(f"{name.format(m=m, b=base)}: match stage wall, synthetic", r["wall_s"],
                                 syn[base]["wall_s"], r.get("wall_ratio_to_base"), "s",
                                 f"same-place verified {r['same_place']} vs {syn[base]['same_place']} of "
                                 f"{r['candidate_same_place']}; cross-place {r['cross_place']} vs "
                                 f"{syn[base]['cross_place']}"))
    return out


def _pipeline_vs_pycolmap(d: dict) -> list[dict]:
    pm, ref = d.get("placemine"), d.get("pycolmap")
    if pm is None:
        return []
    what = f"{d.get('set', '?')} {d.get('photos', '?')} photos at {d.get('max_image_size', '?')} px"
    if ref is None:
        return [_headline(f"{what}: placemine index wall time (pycolmap not run: no ratio)", pm["wall_s"], None,
                          None, "s")]
    unit = "m" if "centre_err_m" in pm else "mm"
    err_a, err_b = pm.get(f"centre_err_{unit}", {}), ref.get(f"centre_err_{unit}", {})
    out = [
        _headline(f"{what}: placemine index / pycolmap's pipeline, wall", pm["wall_s"], ref["wall_s"],
                  ratio(pm["wall_s"], ref["wall_s"]), "s",
                  f"match {pm['stages'].get('match', {}).get('wall_s')} s vs {ref['stages']['match']['wall_s']} s; "
                  f"goal <= 1"),
        _headline("  CPU, placemine / pycolmap", pm["cpu_s_total"], ref["cpu_s_total"],
                  ratio(pm["cpu_s_total"], ref["cpu_s_total"]), "s"),
        _headline("  registered photos, placemine / pycolmap", pm["registered"], ref["registered"],
                  ratio(pm["registered"], ref["registered"]), "",
                  f"verified pairs {pm['verified_pairs']} vs {ref['verified_pairs']}; median camera error "
                  f"{err_a.get('median')} vs {err_b.get('median')} {unit}"),
    ]
    for k, v in d.items():
        if k.startswith("placemine_before_") and isinstance(v, dict):
            out.append(_headline(f"  match CPU, placemine / {k[len('placemine_'):]} (same run)",
                                 pm["stages"].get("match", {}).get("cpu_s"), v["stages"].get("match", {}).get("cpu_s"),
                                 ratio(pm["stages"].get("match", {}).get("cpu_s"),
                                       v["stages"].get("match", {}).get("cpu_s")), "s",
                                 f"verified pairs {pm['verified_pairs']} vs {v['verified_pairs']}"))
    return out


def _features_extractors(d: dict) -> list[dict]:
    tot = d["total"]
    ref = tot.get("pycolmap-sift")
    out = []
    for ex, t in tot.items():
        if ex == "pycolmap-sift":
            continue
        if ref is None:
            out.append(_headline(f"{ex}: CPU seconds per photo (pycolmap not run: no ratio)", t["sec_per_image"],
                                 None, None, "s"))
            continue
        out.append(_headline(f"{ex} / pycolmap SIFT: CPU seconds per photo (one thread)", t["sec_per_image"],
                             ref["sec_per_image"], ratio(t["sec_per_image"], ref["sec_per_image"]), "s"))
        out.append(_headline(f"  {ex} / pycolmap SIFT: verified pairs", t["verified_pairs"], ref["verified_pairs"],
                             ratio(t["verified_pairs"], ref["verified_pairs"]), "",
                             f"of {t['pairs']} pairs of {t['images']} photos"))
    return out


def _retrieval_real(d: dict) -> list[dict]:
    sp, b = d["spatial"], d["build_seconds"]
    vi = d.get("visual_index_default")
    note = (f"pycolmap VisualIndex {vi.get('build_seconds')} s on {vi.get('photos')} other photos "
            f"({CACHED_LABEL}), no ratio" if vi else
            "older layout: its ratios divide by an anchor of another run and are not shown" if d.get("ratios") else "")
    return [_headline(f"mixed {d['images']}: mAP (spatial re-rank)", sp["mAP"], None, None, "", f"P@5 {sp['P@5']}"),
            _headline(f"mixed {d['images']}: vocabulary + index seconds", b["vocab_plus_index"], None, None, "s",
                      note),
            _headline(f"mixed {d['images']}: candidate pairs / all pairs (same run)", d["candidate_pairs"],
                      d["all_pairs"], ratio(d["candidate_pairs"], d["all_pairs"], 4), "",
                      f"{d['pairs_per_image']} pairs / photo")]


def _retrieval_vocab(d: dict) -> list[dict]:
    runs = d["runs"]
    out = []
    for name, r in runs.items():
        secs = r.get("vocab_plus_index_seconds")
        if secs is None:
            continue
        mp = (r.get("spatial") or {}).get("mAP")
        out.append(_headline(f"{d.get('descriptors', '?')} descriptors, {name}: vocabulary + index seconds", secs,
                             None, None, "s", f"{r.get('n_words')} words, mAP {mp}"))
    if runs.get("old_default", {}).get("vocab_plus_index_seconds") and runs.get("default", {}).get(
            "vocab_plus_index_seconds"):
        a, b = runs["old_default"]["vocab_plus_index_seconds"], runs["default"]["vocab_plus_index_seconds"]
        out.append(_headline("  previous default / default: vocabulary + index seconds (same run)", a, b,
                             ratio(a, b)))
    if out and any("ratio_to_visualindex_build" in r for r in runs.values()):
        out[0]["note"] += ("; older layout: its ratios to pycolmap divide by an anchor of another run and are "
                           "not shown")
    return out


def _retrieval_scale(d: list) -> list[dict]:
    out = []
    for r in d:
        goal = r.get("goal_query_ms")
        out.append(_headline(f"simulated {r['images']:,} photos x {r['words_per_image']} words: query ms (median)"
                             + (" / goal" if goal else ""), r["query_ms_median"], goal,
                             ratio(r["query_ms_median"], goal) if goal else None, "ms",
                             f"index {r['index_gb']} GB" + (f" (goal {r['goal_index_gb']} GB)"
                                                            if r.get("goal_index_gb") else "")))
    return out


def _geoloc_cv(d: dict) -> list[dict]:
    rows = d["rows"]
    base = rows["baseline tiny16+Lab 1-NN"]["within"]
    out = []
    for name in ("auto, defaults, nn1_ratio 0.7", "auto, earlier defaults"):
        r = rows.get(name)
        if r is None:
            continue
        for t in ("200", "750", "2500"):
            out.append(_headline(f"Im2GPS3k author cross-validation ({d['queries']} queries): % within {t} km, "
                                 f"{name} / tiny16+Lab 1-NN baseline", r["within"][t], base[t],
                                 ratio(r["within"][t], base[t]), "%",
                                 f"within uncertainty {r.get('within_uncertainty', float('nan')):.3f}"))
    prior, auto = rows.get("prior only (the database's densest point)"), rows.get("auto, defaults, nn1_ratio 0.7")
    for t in ("750", "2500") if prior and auto else ():
        out.append(_headline(f"Im2GPS3k author cross-validation: % within {t} km, auto (defaults) / the prior "
                             "(the database's densest point)", auto["within"][t], prior["within"][t],
                             ratio(auto["within"][t], prior["within"][t]), "%",
                             "what the photo's evidence adds to the database's geography"))
    return out


def _geoloc_words_cv(d: dict) -> list[dict]:
    rows = d["rows"]
    scene = rows["scene descriptors (the defaults' kNN vote)"]["within"]
    out = []
    for name, r in rows.items():
        if not name.endswith(", fused"):
            continue
        for t in ("750", "2500"):
            out.append(_headline(f"Im2GPS3k author cross-validation ({d['queries']} queries): % within {t} km, "
                                 f"{name} / scene descriptors alone (kNN vote)", r["within"][t], scene[t],
                                 ratio(r["within"][t], scene[t]), "%", "exploratory: not used by placemine"))
    return out


def _geoloc_real(d: dict) -> list[dict]:
    out = []
    for name, r in d["results"].items():
        rows = r["rows"]
        auto = rows.get("placemine auto (defaults)")
        if auto is not None:
            base = rows["baseline tiny16+Lab 1-NN"]["within"]
            a = r["auto"]["defaults"]
            for t in ("1", "25", "200", "750", "2500"):
                out.append(_headline(f"{name} ({r['n']} queries): % within {t} km, auto (defaults) / tiny16+Lab "
                                     "1-NN baseline", auto["within"][t], base[t], ratio(auto["within"][t], base[t]),
                                     "%", f"chance {rows['chance']['within'][t]:.3g} %"))
            prior = rows.get("prior (the database's densest point)")
            for t in ("750", "2500") if prior else ():
                out.append(_headline(f"{name}: % within {t} km, auto (defaults) / the prior (every query answered "
                                     "with the database's densest point)", auto["within"][t], prior["within"][t],
                                     ratio(auto["within"][t], prior["within"][t]), "%",
                                     "what the photo's evidence adds to the database's geography"))
            out.append(_headline(f"{name}: share of auto answers within their uncertainty_km (goal 0.45-0.55)",
                                 a["within_uncertainty"], None, None, "",
                                 f"levels {a['methods_used']}; median radius {a['median_uncertainty_km']:.0f} km"))
            continue
        knn = rows["placemine kNN mean-shift (tuned)"]["within"]["750"]
        base = rows["baseline tiny16+Lab 1-NN"]["within"]["750"]
        chance = rows["chance"]["within"]["750"]
        out.append(_headline(f"{name} ({r['n']} queries): % within 750 km, kNN (tuned) / tiny16+Lab 1-NN baseline",
                             knn, base, ratio(knn, base), "%", f"chance {chance:.3g} % (kNN / chance "
                             f"{ratio(knn, chance, 2)}x)"))
    return out


def _distractors(d: dict) -> list[dict]:
    pm, m = d["placemine_index"], d["models"]
    n = d["photos"]
    what = f"{n['labelled']} labelled + {n['im2gps3k']:,} Im2GPS3k photos"
    return [_headline(f"{what}: placemine index seconds (wall)", pm["seconds"], None, None, "s",
                      f"peak RSS {pm['peak_rss_gb_largest_process']} GB (largest process)"),
            _headline(f"{what}: models mixing places", m["models_mixing_places"], None, None, "",
                      f"{m['models']} models, {m['registered']} photos registered "
                      f"({m['registered_labelled']} labelled); {m['places_with_5_photos_one_model']} of "
                      f"{m['places_with_5_photos']} labelled places of >= 5 photos in one model")]


def _replayed_graph(d: dict, rows: dict, key, pairs_what: str, kept_what: str) -> list[dict]:
    """Headlines of a replayed match-graph selection: pairs and known pairs kept, row ``key``
    against row ``None`` (``bench/pair_floor.py``)."""
    base, dflt = rows.get(None), rows.get(key)
    if base is None or dflt is None:
        return []
    out = [_headline(f"{d['images']:,} photos: match-graph pairs{pairs_what} (replayed selection)",
                     dflt["pairs"], base["pairs"], ratio(dflt["pairs"], base["pairs"], 4),
                     "", f"{dflt['pairs_per_photo']} vs {base['pairs_per_photo']} per photo")]
    if "recall" in dflt:
        out.append(_headline(f"{d['images']:,} photos: known {kept_what}", dflt["verified_kept"],
                             base["verified_kept"], ratio(dflt["verified_kept"], base["verified_kept"], 4), "",
                             f"of {d['verified_pairs_known']:,} known; recall {dflt['recall']} vs {base['recall']}"))
    return out


def _pair_floor(d: dict) -> list[dict]:
    return _replayed_graph(d, {r["floor"]: r for r in d["floors"]}, 0.005,
                           " with the 0.005 probability floor / without", "verified pairs kept, floor 0.005 / none")


def _pair_connected(d: dict) -> list[dict]:
    """The connection rule against the filled budget (the floors' rows are as _pair_floor's)."""
    return _replayed_graph(d, {r["connected_pairs_per_image"]: r for r in d.get("connected", [])}, 10,
                           ", 10 connections / filled budget", "pairs kept, 10 connections / filled budget")


def _geoloc_synth(d: dict) -> list[dict]:
    r = d["report"]
    w = r["mean_within_km"]
    knn, nn1, chance = w["knn"]["750"], w["1nn"]["750"], w["chance"]["750"]
    world = (d.get("sweep") or {}).get("world") or {}
    regions = f"{world['regions']} regions, " if world.get("regions") else ""
    what = f"synthetic worlds ({regions}overlap {r['appearance_overlap']}, seeds {r['seeds']})"
    out = [_headline(f"{what}: % within 750 km, kNN / 1-NN", knn, nn1, ratio(knn, nn1), "%",
                     f"chance {chance:.3g} % (kNN / chance {ratio(knn, chance, 2)}x); mean of the seeds")]
    many = d.get("many_worlds")
    if many:  # the hierarchical answer (GeolocConfig() defaults) on many fresh worlds
        m = many["mean"]
        w = m["within_km"]
        auto = w["auto"]["750"]
        best = auto - m["auto_minus_best_750"]  # mean over worlds of max(kNN, 1-NN)
        out.append(_headline(
            f"synthetic worlds, auto answer ({m['worlds']} worlds: {len(many['shapes'])} shapes x seeds "
            f"{tuple(many['seeds'])}, no instance level): % within 750 km, auto / per-world max(kNN, 1-NN)",
            auto, best, ratio(auto, best), "%",
            f"kNN {w['knn']['750']:.4g} %, 1-NN {w['1nn']['750']:.4g} %, chance {w['chance']['750']:.3g} %; "
            f"within uncertainty_km {m['within_uncertainty']:.2f} (goal 0.45-0.55); mean of the worlds"))
    return out


def _explore_mixed(d: dict) -> list[dict]:
    pages = d.get("page_load_seconds") or {}
    return [_headline("mixed 226: placemine explore seconds (wall)", d["explore_seconds"], None, None, "s",
                      f"{d.get('explore_cpu_seconds')} s CPU; {d.get('size_mb')} MB"),
            _headline(f"  {len(pages)} pages offline in headless Chromium: browser CPU seconds per page (median)",
                      d.get("page_load_cpu_median_seconds"), None, None, "s",
                      f"wall median {d.get('page_load_median_seconds')} s; console errors "
                      f"{len(d.get('console_errors') or {})}, network requests {len(d.get('network_requests') or {})}")]


def _reader_waits(d: dict) -> list[dict]:
    a = d["all"]
    return [_headline("readers while `placemine index` writes: largest wait of a read-only open (s)", a["max_s"],
                      None, None, "s", f"median {a['median_s']:.3f} s over {a['reads']} reads; "
                      f"{len(d.get('refused') or [])} refused; goal: a few seconds")]


def _small_collections(d: dict) -> list[dict]:
    return [_headline(f"{r['photos']} photos: seconds retrieval saves net (matching saved - vocab - retrieve)",
                      r["net_saved_s"], None, None, "s",
                      f"{r['pairs_retrieval']} of {r['pairs_exhaustive']} pairs kept") for r in d["rows"]]


def _query_speed(d: dict) -> list[dict]:
    if "collections" in d:  # medians of whole processes, per collection (issue 33's goals)
        rows = []
        for c in d["collections"]:
            h, ref = c["here"], c.get("reference")
            one, after = h["one_query"]["wall_median_s"], h["batch"]["per_photo_after_first_s"]
            r1 = ref["one_query"]["wall_median_s"] if ref else None
            ra = ref["batch"]["per_photo_after_first_s"] if ref else None
            note = "; anchor: the reference checkout, same run" if ref else ""
            rows += [_headline(f"query, {c['collection_photos']}-photo collection: one photo, one process "
                               f"(wall, median of {d['runs']})", one, r1, ratio(one, r1, 3) if ref else None, "s",
                               f"goal <= 0.8 at 200 photos, 1.2 at 5,000{note}"),
                     _headline(f"query, {c['collection_photos']}-photo collection: seconds per photo after the "
                               f"first of {h['batch']['photos']} (one process, median of {d['runs']})", after, ra,
                               ratio(after, ra, 3) if ref else None, "s", f"goal <= 0.2{note}")]
        return rows
    per = d["batch_per_photo_s"][1:] or d["batch_per_photo_s"]
    cold = d["cold_s"]
    ref = d.get("reference")
    after, cold_mean = sum(per) / len(per), sum(cold) / len(cold)
    ref_after = ref["after_first_mean_s"] if ref else None
    ref_cold = sum(ref["cold_s"]) / len(ref["cold_s"]) if ref else None
    # the reference is the same photos through another checkout's code in the same run
    return [_headline(f"query, {d['collection_photos']}-photo collection: seconds per photo after the first "
                      "(mean, one process)", after, ref_after, ratio(after, ref_after, 3) if ref else None, "s",
                      f"start-up + index load {d['batch_startup_s']:.2f} s; goal <= 0.5"
                      + ("; anchor: the reference checkout, same run" if ref else "")),
            _headline(f"query, {d['collection_photos']}-photo collection: seconds per photo, one process each "
                      f"(mean of {len(cold)})", cold_mean, ref_cold, ratio(cold_mean, ref_cold, 3) if ref else None,
                      "s", "goal <= 1.5" + ("; anchor: the reference checkout, same run" if ref else ""))]


def _incremental(d: dict) -> list[dict]:
    r, a = d["runs"], d["agreement"]
    n, add = d["photos_base"], d["photos_added"]
    return [_headline(f"rerun of `placemine index` on an unchanged {n}-photo database", r["unchanged"]["seconds"],
                      None, None, "s"),
            _headline(f"rerun after adding {add} photos to {n} vs indexing all {n + add} from scratch",
                      r["added"]["seconds"], r["scratch_all"]["seconds"],
                      ratio(r["added"]["seconds"], r["scratch_all"]["seconds"], 4), "s",
                      f"same models as from scratch: {a['same_models']} ({a['models_a']} models); "
                      f"goal <= 0.10")]


def _scale(d: dict) -> list[dict]:
    runs, g = d.get("runs", {}), d.get("growth", {})
    out = []
    for n, r in runs.items():
        ix, q = r.get("index", {}), r.get("quality", {})
        out.append(_headline(f"`placemine index` of a {n}-photo synthetic collection: wall (no anchor)",
                             ix.get("seconds"), None, None, "s",
                             f"peak memory {ix.get('peak_pss_gb')} GB (summed PSS); places reconstructed "
                             f"{q.get('reconstructed')} of {q.get('places')}, models mixing places "
                             f"{q.get('mixing')}"))
    if g.get("time_exponent_first_last") is not None:
        ns = list(runs)
        out.append(_headline(f"time growth exponent {ns[0]} -> {ns[-1]} photos (no anchor)",
                             g["time_exponent_first_last"], None, None, "", "goal <= 1.05"))
    for step, r in (g.get("peak_pss_ratio") or {}).items():
        out.append(_headline(f"peak memory growth {step} photos (no anchor)", r, None, None, "x",
                             "goal <= 1.2 from 1000 to 5000" if step == "1000->5000" else ""))
    return out


def _retrieve_workers(d: dict) -> list[dict]:
    runs = d.get("runs", {})
    c, w = runs.get("coordinator"), runs.get("workers_2")
    if c is None or w is None:
        return []
    return [_headline("`placemine retrieve` queries, wall: 2 query workers / the coordinator alone", w["wall_s"],
                      c["wall_s"], d.get("wall_ratio_workers_2_over_coordinator"), "s",
                      f"{c['counts'].get('queries')} queries; same tables: {d.get('same_tables')}")]


def _retrieval_unseen(d: dict) -> list[dict]:
    out = []
    for name, row in d.get("sets", {}).items():
        pm, pc = row.get("placemine_default"), row.get("pycolmap_vocab_tree")
        if pm is None:
            continue
        what = f"{name} ({'tuning' if row.get('tuning') else 'reporting only'}, {row.get('photos', '?')} photos)"
        before = row.get("placemine_before (no embedding, tiered inliers)")
        note = f"before the embedding {before['mAP@20']}" if before else ""
        if pc is None:
            out.append(_headline(f"{what}: top-20 mAP (pycolmap not run here: no ratio)", pm["mAP@20"], None, None,
                                 "", note))
        else:
            out.append(_headline(f"{what}: top-20 mAP, placemine / pycolmap vocab tree", pm["mAP@20"],
                                 pc["mAP@20"], ratio(pm["mAP@20"], pc["mAP@20"]), "", note))
    return out


def _retrieval_transfer(d: dict) -> list[dict]:
    summ = d.get("summary", {})
    default = d.get("choice", {}).get("default")
    pm, pc = summ.get(f"placemine_{default}"), summ.get("pycolmap")
    if pm is None or pc is None:
        return []
    n = len(d.get("tuning_sets", []))
    note = (f"pycolmap's vocab tree on the same features in the same run; leave-one-set-out mean / worst "
            f"{d['choice'].get('loso_mean')} / {d['choice'].get('loso_worst')}")
    return [_headline(f"{n} tuning sets, top-20 mAP mean: placemine ({default}) / pycolmap vocab tree", pm["mean"],
                      pc["mean"], ratio(pm["mean"], pc["mean"]), "", note),
            _headline(f"{n} tuning sets, top-20 mAP of the worst set ({pm['worst_set']} / {pc['worst_set']}): "
                      "placemine / pycolmap", pm["worst"], pc["worst"], ratio(pm["worst"], pc["worst"]), "")]


def _retrieval_fit_score(d: dict) -> list[dict]:
    top = next((b for b in d.get("bands_fitted", []) if b["score"].startswith("[0.9")), None)
    return [_headline(f"retrieval score logistic fitted on {', '.join(d['sets'])}: same-place share of "
                      "pairs scored >= 0.9 (no anchor)", top and top["same_place_share"], None, None, "",
                      f"{d['pairs']} pairs; FUSION_LOGIT {d['fitted']}")]


def _retrieval_assign(d: dict) -> list[dict]:
    out = []
    names = {"hnsw": "the HNSW graph", "lists": "the words' inverted file"}
    for name, row in d.get("sets", {}).items():
        e = row.get("placemine_default_assign_exact")
        a = row.get("assignment", {})
        what = f"{name} ({'tuning' if row.get('tuning') else 'reporting only'}, {row.get('photos', '?')} photos)"
        for kind, label in names.items():
            r = row.get(f"placemine_default_assign_{kind}")
            if r is None or e is None:
                continue
            same = a.get(f"same_word_share_exact_{kind}", a.get("same_word_share", "?"))
            out.append(_headline(f"{what}: top-20 mAP, collection words by {label} / by the exact search",
                                 r["mAP@20"], e["mAP@20"], ratio(r["mAP@20"], e["mAP@20"], 4), "",
                                 f"{a.get('vocab', {}).get('n_words', '?')} words; same word for "
                                 f"{same} of descriptors"))
    return out


def _assign_speed(d: dict) -> list[dict]:
    out = []
    for r in d.get("dbs", []):
        what = f"word assignment, {r['photos']} of {r['photos_in_db']} photos ({r['descriptors']:,} descriptors, " \
               f"{r['n_words']:,} words)"
        for kind, label in (("hnsw", "HNSW graph"), ("lists", "words' inverted file")):
            if kind not in r:
                continue
            same = r.get(f"same_word_share_{kind}", r.get("same_word_share"))
            out.append(_headline(f"{what}: seconds, {label} / exact search", r[kind]["seconds"],
                                 r["exact"]["seconds"], ratio(r[kind]["seconds"], r["exact"]["seconds"]), "s",
                                 f"same word for {same} of descriptors"))
    return out


def _vanishing(d: dict) -> list[dict]:
    sy = d["synthetic"]
    size = "x".join(str(v) for v in sy["size"])
    met = sy["metrology"]
    out = [_headline(f"synthetic {size} ({sy['photos']} photos): focal from lines, share of photos reporting it",
                     sy["focal_reported_share"], None, None, "",
                     f"{sy['focal_within_5pct_share']:.1%} of those within 5 % (median {sy['focal_median_rel_err']:.2%})"),
           _headline("  vertical within 2 degrees, share of photos reporting it", sy["vertical_within_2deg_share"],
                     None, None, "", f"reported by {sy['vertical_reported_share']:.1%} "
                                     f"({sy['with_exif_hint']['vertical_reported_share']:.1%} with the EXIF focal)"),
           _headline("  vanishing point stage, CPU seconds per photo (median)", sy["seconds_per_photo"]["cpu_median"],
                     None, None, "s", f"p90 {sy['seconds_per_photo']['cpu_p90']} s"),
           _headline(f"  metrology from one reference: median relative height error ({met['measurements']} heights)",
                     met["median_rel_err"], None, None, "", f"{met['within_3pct_share']:.1%} within 3 %")]
    cp = d.get("calibration_prior")
    if cp:
        vp, none, ex = cp["no_exif_vanishing_prior"], cp["no_exif_no_prior"], cp["with_exif"]
        out.append(_headline(f"no EXIF focal ({cp['photos']} photos): median camera-centre error (m), "
                             "vanishing prior / no prior", vp["median_centre_err_m"], none["median_centre_err_m"],
                             ratio(vp["median_centre_err_m"], none["median_centre_err_m"]), "m",
                             f"registered {vp['registered']} / {none['registered']}; with EXIF "
                             f"{ex['median_centre_err_m']} m, {ex['registered']} registered"))
        mc = cp.get("model_check")
        if mc:
            out.append(_headline(f"measure's check from the model: median relative height error "
                                 f"({mc['with_model_height']} of {mc['visible_edges']} facade lines)",
                                 mc["median_rel_err"], None, None, "", f"{mc['within_5pct_share']:.1%} within 5 %"))
    for name, r in (d.get("real_calibrated") or {}).items():
        out.append(_headline(f"{name}: focal from lines, median relative error against calibrated K",
                             r["vp_median_rel_err"], None, None, "",
                             f"{r['vp_focal_reported']} of {r['photos']} photos reported, {r['vp_within_5pct']} within 5 %"))
    return out


def _popup(d: dict) -> list[dict]:
    syn = d["synthetic"]
    base = syn["baseline_majority"]["pixel_accuracy"]
    pc = syn["per_class"]
    real = [r for r in d.get("real", []) if "error" not in r]
    return [_headline(f"pop-up labels, {syn['photos']} synthetic photos of unseen worlds {tuple(syn['seeds'])}: "
                      "pixel accuracy / every pixel the commonest class", syn["pixel_accuracy"], base,
                      ratio(syn["pixel_accuracy"], base), "",
                      f"ground {pc['ground']}, vertical {pc['vertical']}, sky {pc['sky']}; "
                      f"per photo min {syn['per_photo_min']}; row prior {syn['baseline_row_prior']}"),
            _headline(f"  {len(real)} real photos popped up (looked at: bench/README.md)",
                      len(real), None, None, "photos",
                      f"median {sorted(r['wall_s'] for r in real)[len(real) // 2] if real else None} s each")]


def _browse(d: dict) -> list[dict]:
    out = []
    for k, (name, v) in enumerate(d.get("goals", {}).items()):
        what = f"browse on report seeds {d['report_seeds']}: " if k == 0 else "  "
        out.append(_headline(f"{what}{name}, worst seed (goal {v['goal']})", v["report_worst"], None, None, "",
                             f"mean {v['report_mean']}; tuning seeds {v['tune']}; "
                             + ("met on every report seed" if v["met_on_every_report_seed"] else "NOT met")))
    sp = d.get("speed_1000")
    if sp:
        load = f"load {sp['loadavg_start']} -> {sp['loadavg_end']} ({sp['started']})"
        out.append(_headline(f"  related-views + find-orbits on {sp['db']}, whole processes, wall (goal <= 60 s)",
                             sp["related_plus_orbits_wall_s"], None, None, "s",
                             f"CPU {sp['related_plus_orbits_cpu_s']} s; median of {sp['runs']}; {load}"))
        for c in ("photos-of", "annotate"):
            out.append(_headline(f"  {c} at 1,000 photos, whole process, wall (goal <= 1 s)", sp[c]["wall_s_median"],
                                 None, None, "s", f"CPU {sp[c]['cpu_s_median']} s; {load}"))
    return out


def _browse_real(d: dict) -> list[dict]:
    out = []
    for name, r in d.get("sets", {}).items():
        rel = r.get("related_left_right_vs_true_cameras")
        out.append(_headline(f"browse real {name}: label on {(r['annotate'] or {}).get('photo')} shown on photos",
                             len(r["label_shown_on"]), None, None, "photos",
                             f"photos-of {len(r['photos_of'] or [])}; path {len((r['path'] or {}).get('steps', []))} steps; "
                             f"orbits {[len(g['photos']) for g in r['orbits']]}"
                             + (f"; left/right right vs true cameras {rel['right']} of {rel['given']}" if rel else "")))
    return out


def _events(d: dict) -> list[dict]:
    e2e = d.get("end_to_end") or {}
    heads = [_headline(f"objects / events, synthetic seeds {d['test_seeds']}: places labelled right (goal >= 0.9)",
                       d["test_accuracy_shipped"], None, None, "",
                       f"{d['test_places']} places, {d['test_events']} events; thresholds from seeds {d['train_seeds']}")]
    if e2e:
        heads.append(_headline("  end to end through placemine index: places labelled right", e2e["accuracy"], None,
                               None, "", f"{e2e['places_found']} places found"))
    return heads


def _events_real(d: dict) -> list[dict]:
    places = d["places"]
    return [_headline("objects / events, real folders: places labelled object", sum(p["kind"] == "object" for p in places),
                      len(places), None, "", ", ".join(f"{p['folder']} {p['kind']}" for p in places))]


# (JSON under bench/results/, the script and options that wrote it, how to read its headlines)
def _timelapse(d: dict) -> list[dict]:
    out = []
    for part in ("fixed", "model", "webcam", "internet"):
        for a in d.get(part, {}).get("alignment", []):
            out.append(_headline(f"time-lapse {part} place {a['place']} view {a['view_cluster']}, {a['frames']} frames: "
                                 "median alignment to the reference (goal <= 2 px)", a["median_alignment_px"], None,
                                 None, "px", f"share within 2 px {a['share_within_2px']}"))
    fx = d.get("fixed", {})
    if "change" in fx:
        c = fx["change"]
        out.append(_headline("  synthetic webcam lasting change: absent before / present after (goal >= 0.95 each)",
                             c["absent_before"], None, None, "", f"present after {c['present_after']}"))
    for role in ("tuning", "report"):
        g = d.get("time", {}).get(role)
        if g:
            out.append(_headline(f"  synthtime lasting changes, {role} seeds {g['seeds']}: passing (>= 0.95 absent before "
                                 "and present after)", g["changes_passing"], None, None, "",
                                 f"of {g['changes_judged']} judged; worst share {g['worst_share']}"))
    if "stabilisation" in fx:
        s = fx["stabilisation"]
        out.append(_headline("  filtered vs unfiltered difference from occluder-free photos, RMS (goal < 0.5)",
                             s.get("ratio_rmse"), None, None, "", f"mean-abs ratio {s['ratio']}"))
    if "speed" in d:
        t = d["speed"]["timelapse"]
        if "median_seconds" in t:
            out.append(_headline(f"  placemine timelapse of {t['frames']} frames at 640x480, whole process, median of "
                                 f"{t['runs']} (goal <= 60 s)", t["median_seconds"], None, None, "s",
                                 f"CPU {t['median_cpu_seconds']} s; 1-min load {t['loadavg_1min_median']}"))
        else:
            out.append(_headline(f"  placemine timelapse of {t['frames']} frames at 640x480, whole process (goal <= 60 s)",
                                 t["seconds"], None, None, "s", f"load {t['loadavg_start']} -> {t['loadavg_end']}"))
    return out


def _explore_viewer(d: dict) -> list[dict]:
    b = d.get("browser", {})
    return [
        _headline(f"photo viewer on a {d['photos']:,}-photo model: page bytes (views file loaded on the first box)",
                  d["page_bytes"], None, None, "B", f"without the viewer {d['page_bytes_without_viewer']:,}; "
                  f"views file {d['views_file_bytes']:,}"),
        _headline("  page load in headless Chromium, wall", b.get("load_seconds"), None, None, "s",
                  f"CPU {b.get('load_cpu_seconds')} s at load {b.get('loadavg_at_load')}"),
        _headline("  photos-of a drawn box in the page (after the first)", b.get("photos_of_seconds"), None, None, "s",
                  f"first {b.get('photos_of_first_seconds (loads the views file)')} s; "
                  f"{b.get('path_photos')}-photo path {b.get('path_seconds')} s"),
    ]


SOURCES = [
    ("sfm_mixed.json", "sfm_mixed.py --with-pycolmap", _sfm_mixed),
    ("sfm_strecha.json", "sfm_strecha.py", _sfm_strecha),
    ("sfm_strecha_together.json", "sfm_strecha_together.py", _sfm_strecha_together),
    ("sfm_small_sets.json", "sfm_small_sets.py --variant ...", _sfm_small_sets),
    ("retrieval_anchor62.json", "retrieval_anchor62.py", _anchor62),
    ("retrieval_colmap_anchor.json", "retrieval_colmap_anchor.py", _colmap_anchor),
    ("retrieval_pruning_real.json", "retrieval_pruning.py --set real --pairs stratified",
     _pruning("mixed 226")),
    ("retrieval_pruning_synth.json", "retrieval_pruning.py --set synth", _pruning("synthetic 310")),
    ("retrieval_pruning_validation.json", "retrieval_pruning.py --set validation", _pruning("validation 104")),
    ("dask_workers.json", "dask_workers.py", _dask),
    ("summarize_synth.json", "summarize_synth.py", _summarize_synth),
    ("summarize_mixed.json", "summarize_mixed.py", _summarize_mixed),
    ("summarize_speed.json", "summarize_speed.py", _summarize_speed),
    ("sfm_mixed_pycolmap.json", "sfm_mixed.py --pycolmap-only", _sfm_mixed_pycolmap),
    ("sfm_sceaux.json", "sfm_strecha.py (sceaux_castle)", _sfm_strecha),
    ("sfm_synth.json", "sfm_synth.py", _sfm_synth),
    ("sfm_match_speed.json", "sfm_match_speed.py", _sfm_match_speed),
    ("pipeline_vs_pycolmap.json", "pipeline_vs_pycolmap.py (the matching changes, on a quiet machine)",
     _pipeline_vs_pycolmap),
    ("match_screen.json", "match_screen.py --multipliers 3,2,1 --db index_500.duckdb --truth ...", _match_screen),
    ("match_trials.json", "match_screen.py --setting min_trials --values 100,25 --validation --db index_500.duckdb "
                          "--truth ...", _match_screen),
    ("match_group_ab.json", "match_group_ab.py --db index_500.duckdb --before 47b9ae6 --offset 3000",
     _match_group_ab),
    ("features_extractors.json", "features_extractors.py", _features_extractors),
    ("retrieval_real.json", "retrieval_real.py", _retrieval_real),
    ("retrieval_unseen.json", "retrieval_unseen.py --sets tune62 validation", _retrieval_unseen),
    ("retrieval_transfer.json", "retrieval_transfer.py (pycolmap in the same run)", _retrieval_transfer),
    ("retrieval_fit_score.json", "retrieval_fit_score.py --sets tune62", _retrieval_fit_score),
    ("retrieval_vocab.json", "retrieval_vocab.py", _retrieval_vocab),
    ("retrieval_scale.json", "retrieval_scale.py", _retrieval_scale),
    ("geoloc_real.json", "geoloc_real.py --indexed-db (a copy of distractors.py --keep's)", _geoloc_real),
    ("geoloc_cv.json", "geoloc_cv.py --db (geoloc_real.py's described copy)", _geoloc_cv),
    ("geoloc_words_cv.json", "geoloc_words_cv.py --db (distractors.py --keep's, described with every kind)",
     _geoloc_words_cv),
    ("distractors.json", "distractors.py", _distractors),
    ("pair_floor_distractors.json", "pair_floor.py --db (distractors' lists) --truth-db (mixed 226) --prefix-groups",
     _pair_floor),
    ("pair_floor_connected_real.json", "pair_floor.py --db (226 labelled) --truth-db (exhaustively matched)",
     _pair_connected),
    ("pair_floor_connected_validation.json", "pair_floor.py --db (validation) --truth-db (exhaustively matched)",
     _pair_connected),
    ("pair_floor_connected_synth2000.json", "pair_floor.py --db (2,000 synthetic) --truth-synth (same-place pairs)",
     _pair_connected),
    ("geoloc_synth.json", "geoloc_synth.py", _geoloc_synth),
    ("explore_mixed.json", "explore_mixed.py", _explore_mixed),
    ("small_collections.json", "small_collections.py", _small_collections),
    ("query_speed.json", "query_speed.py", _query_speed),
    ("reader_waits.json", "reader_waits.py", _reader_waits),
    ("incremental.json", "incremental.py --photos 240", _incremental),
    ("incremental_1000.json", "incremental.py --photos 1000", _incremental),
    ("scale.json", "scale.py --sizes 500,1000,5000 (a clean-clone CI at nice 19 beside the 5,000), "
                   "feature blocks indexed by photo, one-buffer vocabulary sample, arena by pread, "
                   "malloc_trim after each task and chunk", _scale),
    ("retrieve_workers.json", "retrieve_workers.py --db (a copy of scale.py's index_2000)", _retrieve_workers),
    ("assign_speed.json", "assign_speed.py --db (copies of scale.py's index_1000 and index_500)", _assign_speed),
    ("vanishing.json", "vanishing.py", _vanishing),

    ("popup.json", "popup.py", _popup),
    ("browse.json", "browse.py (--only speed --db1000 --photos1000 for speed_1000)", _browse),
    ("browse_real.json", "browse_real.py", _browse_real),
    ("events.json", "events.py --cache DIR --e2e 300", _events),
    ("events_real.json", "events.py's _real (webcam_tilde, sceaux_castle, kapture_maupertuis), run on its own",
     _events_real),
    ("retrieval_assign_lists.json", "retrieval_unseen.py --sets tune62 validation --variants default "
                                    "--assign exact hnsw lists --no-anchor", _retrieval_assign),
    ("timelapse.json", "timelapse.py", _timelapse),
    ("explore_viewer.json", "explore_viewer.py", _explore_viewer),
]
# The JSONs under bench/results/ that hold no benchmark run: pycolmap anchor figures other scripts read.
NOT_RUNS = ("anchors.json", "anchors_sfm.json")


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.4g}" if abs(v) < 1000 else f"{v:,.0f}"
    return f"{v:,}" if isinstance(v, int) else str(v)


# the names earlier layouts gave the load averages at the start and the end of a run
_LOAD_KEYS = (("loadavg_start", "loadavg_end"), ("load_avg_start", "load_avg_end"), ("load_start", "load_end"),
              ("load_average_at_start", "load_average_at_end"), ("load_avg_1min_at_start", "load_avg_1min_at_end"))


def _run_stamp(d) -> dict:
    """``started`` and ``loadavg_start`` / ``loadavg_end`` of a report, whatever its layout."""
    if not isinstance(d, dict):
        return {}
    out = {"started": d["started"]} if d.get("started") else {}
    for a, b in _LOAD_KEYS:
        if d.get(a) is not None:
            out.update(loadavg_start=d[a], loadavg_end=d.get(b))
            break
    return out


def collect(since: float | None = None, results_dir: Path = RESULTS) -> list[dict]:
    """One dict per source: ``file``, ``script``, ``written`` (its mtime), ``this_run`` (written
    after ``since``; None without it), ``run`` (started / load averages it recorded),
    ``headlines`` (or ``missing`` / ``error``)."""
    out = []
    for fname, script, read in SOURCES:
        p = results_dir / fname
        item: dict = {"file": f"bench/results/{fname}", "script": f"bench/{script}"}
        if not p.exists():
            item["missing"] = True
            out.append(item)
            continue
        try:
            d = json.loads(p.read_text())
            # when the run happened: its own stamp (a checkout resets file times), else the file's
            stamp = d.get("started") if isinstance(d, dict) else None
            when = (time.mktime(time.strptime(stamp, "%Y-%m-%d %H:%M:%S")) if stamp
                    else os.path.getmtime(p))
            item["written"] = (f"run started {stamp}" if stamp else
                               "file dated " + time.strftime("%Y-%m-%d %H:%M", time.localtime(when))
                               + " (the JSON records no start time)")
            item["this_run"] = None if since is None else when >= since
            item["run"] = _run_stamp(d)
            item["headlines"] = read(d)
        except (KeyError, TypeError, ValueError) as e:  # an older JSON layout
            item["error"] = f"cannot read its headlines ({type(e).__name__}: {e})"
        out.append(item)
    return out


def _fmt_load(v) -> str:
    if v is None:
        return "? (not recorded)"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"
    return f"{v:.2f}"


def unlisted(results_dir: Path = RESULTS) -> list[str]:
    """Benchmark JSONs under bench/results/ that no source reads (a new benchmark without headlines)."""
    known = {f for f, _, _ in SOURCES} | set(NOT_RUNS)
    return sorted(p.name for p in results_dir.glob("*.json") if p.name not in known)


def stray(bench_dir: Path = BENCH) -> list[str]:
    """JSONs directly in bench/ (a benchmark's old default path): results belong in bench/results/."""
    return sorted(p.name for p in bench_dir.glob("*.json"))


def render(items: list[dict]) -> str:
    lines = [f"Headline figures (ratios divide two figures of the same run; '{CACHED_LABEL}' figures "
             f"are never divided into)"]
    for it in items:
        when = ("" if it.get("this_run") is None else
                " [this make bench]" if it.get("this_run") else " [EARLIER RUN: not from this make bench]")
        lines.append(f"\n{it['file']} ({it['script']}){when}")
        if it.get("missing"):
            lines.append("  not written: run the script")
            continue
        run = it.get("run", {})
        lines.append(f"  {it['written']}; load average {_fmt_load(run.get('loadavg_start'))} -> "
                     f"{_fmt_load(run.get('loadavg_end'))}")
        if "error" in it:
            lines.append("  " + it["error"])
            continue
        for h in it["headlines"]:
            u = f" {h['unit']}" if h["unit"] else ""
            s = f"  {h['headline']}: {_fmt(h['placemine'])}{u}"
            if h["anchor"] is not None:
                s += f" vs {_fmt(h['anchor'])}{u} = {_fmt(h['ratio'])}x"
            if h["note"]:
                s += f"  ({h['note']})"
            lines.append(s)
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--since", type=float, default=None,
                    help="seconds since the epoch when this make bench started: older JSONs are flagged")
    ap.add_argument("--json", default=None, help="also write the headlines here")
    args = ap.parse_args()
    items = collect(args.since)
    print(render(items))
    extra = unlisted()
    if extra:
        print(f"\nJSONs no headline reads (add them to SOURCES): {', '.join(extra)}")
    outside = stray()
    if outside:
        print(f"\nJSONs outside bench/results/ (move them there; one current result per benchmark): "
              f"{', '.join(outside)}")
    if args.json:
        Path(args.json).write_text(json.dumps(items, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
