"""Photo pop-up: pixel accuracy of the ground / vertical / sky labelling on synthetic worlds the
classifier never saw (seeds 1000 on; training used 0..5), against trivial baselines, and the
pop-up of the real photos (Sceaux, Lund, Sacre Coeur) written for looking at.

    .venv/bin/python bench/popup.py [--seeds 1000 1001 1002] [--real 3] [--out bench/results/popup.json]

Writes, besides the JSON, ``--look DIR`` (default /tmp/popup-look): per real photo the overlay,
the PLY and the page (open ``DIR/<set>_<name>.html``) and a contact sheet of the synthetic
overlays (``DIR/synthetic_sheet.png``: photo, truth, prediction per row).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from measure import result_path, run_started, timed, write_report  # noqa: E402

REAL_SETS = ("sceaux_castle", "opensfm_lund", "hloc_sacre_coeur")
DATA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()


def synthetic_accuracy(seeds, work: Path, look: Path, model, per_place: int = 4) -> dict:
    from placemine.popup import (
        LABEL_RGB,
        labelled_collection,
        lines_horizon,
        photo_focal_px,
        pixel_accuracy,
        read_labels,
        read_rgb,
    )
    from placemine.synth import SynthConfig
    from sfm.popup import label_photo

    preds, truths, rows, per_photo, with_lines, n_horizon = [], [], [], [], [], 0
    for seed in seeds:
        pairs = labelled_collection(work / f"eval{seed}", SynthConfig(places=5, per_place=per_place, regions=5,
                                                                      seed=seed))
        for photo, lab in pairs:
            rgb, truth = read_rgb(photo), read_labels(lab)
            pred = label_photo(rgb, model)
            preds.append(pred)
            truths.append(truth)
            per_photo.append(float((pred == truth).mean()))
            # as `placemine popup` labels: the lines' horizon constrains the classes
            line, _ = lines_horizon(photo, rgb.shape[1], rgb.shape[0], photo_focal_px(photo))
            n_horizon += line is not None
            with_lines.append(label_photo(rgb, model, horizon=line).ravel())
            if len(rows) < 6:
                rows.append(np.concatenate([rgb, LABEL_RGB[truth].astype(np.uint8), LABEL_RGB[pred].astype(np.uint8)], 1))
    P, T = np.concatenate([p.ravel() for p in preds]), np.concatenate([t.ravel() for t in truths])
    acc = pixel_accuracy(P, T)
    # Baselines: every pixel the commonest class; the best class per image row (position alone,
    # fitted on these very photos: an upper bound for any rule on height alone).
    major = int(np.bincount(T, minlength=3).argmax())
    h = truths[0].shape[0]
    rows_t = np.stack([t for t in truths])  # (n, H, W)
    best_per_row = np.array([np.bincount(rows_t[:, r].ravel(), minlength=3).argmax() for r in range(h)])
    row_pred = np.broadcast_to(best_per_row[None, :, None], rows_t.shape)
    lines_acc = pixel_accuracy(np.concatenate(with_lines), T)
    acc.update({"with_lines_horizon": {**lines_acc, "photos_with_horizon": n_horizon},
                "photos": len(preds), "seeds": list(seeds),
                "per_photo_min": round(min(per_photo), 4), "per_photo_median": round(float(np.median(per_photo)), 4),
                "baseline_majority": {"class": major, "pixel_accuracy": round(float((T == major).mean()), 4)},
                "baseline_row_prior": round(float((row_pred == rows_t).mean()), 4),
                "truth_shares": (np.bincount(T, minlength=3) / len(T)).round(4).tolist()})
    from PIL import Image

    Image.fromarray(np.concatenate(rows, 0)).save(look / "synthetic_sheet.png")
    return acc


def real_popups(n_per_set: int, look: Path, model) -> list[dict]:
    from placemine.popup import PopupOutput, popup_photo

    out = []
    for s in REAL_SETS:
        folder = DATA / s
        if not folder.is_dir():
            out.append({"set": s, "error": f"missing {folder}"})
            continue
        photos = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
        step = max(1, len(photos) // max(1, n_per_set))
        for p in photos[::step][:n_per_set]:
            t0 = time.perf_counter()
            r = popup_photo(p, look, model, output=PopupOutput(name=f"{s}_{p.stem}"))
            r["set"] = s
            r["wall_s"] = round(time.perf_counter() - t0, 2)
            out.append(r)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002])
    ap.add_argument("--real", type=int, default=3, help="photos per real set")
    ap.add_argument("--look", default="/tmp/popup-look")
    ap.add_argument("--out", default=str(result_path(__file__)))
    args = ap.parse_args()
    from sfm.popup import load_model
    from sfm.popup_model import DEFAULT_MODEL

    model = load_model()
    look = Path(args.look)
    look.mkdir(parents=True, exist_ok=True)
    report = run_started()
    report["model"] = {"file": str(DEFAULT_MODEL.name), "bytes": DEFAULT_MODEL.stat().st_size, **model.meta_}
    with tempfile.TemporaryDirectory(prefix="popup-bench-") as tmp:
        with timed(report, "synthetic_timing"):
            report["synthetic"] = synthetic_accuracy(args.seeds, Path(tmp), look, model)
    with timed(report, "real_timing"):
        report["real"] = real_popups(args.real, look, model)
    report["look_dir"] = str(look)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
