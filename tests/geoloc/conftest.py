"""Fixtures of the geoloc tests: small stores whose ``images`` rows point at generated photos."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from index.store import Store


def scene(rng: np.random.Generator, sky, ground, angle_deg: float, freq: float, horizon: float,
          w: int = 160, h: int = 120) -> np.ndarray:
    """A toy outdoor photo: sky and ground colours, a striped texture, a horizon line (RGB uint8)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    th = np.radians(angle_deg)
    stripes = np.sin(2 * np.pi * freq * (x * np.cos(th) + y * np.sin(th)) + rng.uniform(0, 6.28))
    img = np.where((y < horizon * h)[:, :, None], np.asarray(sky, np.float32),
                   np.asarray(ground, np.float32) * (1 + 0.25 * stripes[:, :, None]))
    img = img + rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_photo(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def insert_images(store: Store, root: Path, rows: list[tuple[str, float | None, float | None]]) -> np.ndarray:
    """Insert ``images`` rows (path relative to root, lat, lon) for files already written.

    Stands in for ``placemine ingest`` so the geoloc tests do not depend on it.
    """
    ids = store.next_ids("image_id_seq", len(rows))
    data = {"image_id": ids.astype(np.int32), "path": [], "root": [], "content_hash": [], "bytes": [],
            "width": [], "height": [], "lat_deg": [], "lon_deg": [], "gps_source": []}
    for rel, lat, lon in rows:
        f = root / rel
        b = f.read_bytes()
        im = cv2.imread(str(f))
        data["path"].append(rel)
        data["root"].append(str(root))
        data["content_hash"].append(hashlib.blake2b(b, digest_size=20).hexdigest())
        data["bytes"].append(len(b))
        data["height"].append(im.shape[0])
        data["width"].append(im.shape[1])
        data["lat_deg"].append(lat)
        data["lon_deg"].append(lon)
        data["gps_source"].append("exif" if lat is not None else None)
    import pyarrow as pa

    tbl = pa.table({k: (pa.array(v, type=pa.float64()) if k in ("lat_deg", "lon_deg") else pa.array(v))
                    for k, v in data.items()})
    with store.transaction():
        store.insert_arrow("images", tbl)
    return ids


# Three toy regions: (lat, lon), sky, ground, stripe angle, stripe frequency, horizon.
REGIONS = [((48.85, 2.35), (120, 160, 220), (90, 140, 70), 0.0, 0.08, 0.45),
           ((-33.87, 151.21), (230, 170, 120), (200, 180, 120), 60.0, 0.15, 0.30),
           ((35.68, 139.65), (80, 80, 110), (60, 60, 70), 120.0, 0.04, 0.60)]


@pytest.fixture()
def toy_store(tmp_path):
    """A store of 3 regions x 5 photos with GPS, 3 photos without GPS (looking like region 0),
    and one corrupt file. Returns (store, root, info dict)."""
    root = tmp_path / "photos"
    rng = np.random.default_rng(3)
    rows = []
    for r, ((lat, lon), sky, ground, ang, fr, hor) in enumerate(REGIONS):
        for i in range(5):
            rel = f"r{r}/{i}.png"
            write_photo(root / rel, scene(rng, sky, ground, ang + rng.normal(0, 4), fr, hor + rng.normal(0, 0.02)))
            rows.append((rel, lat + rng.normal(0, 0.05), lon + rng.normal(0, 0.05)))
    (lat, lon), sky, ground, ang, fr, hor = REGIONS[0]
    for i in range(3):
        rel = f"nogps/{i}.png"
        write_photo(root / rel, scene(rng, sky, ground, ang, fr, hor))
        rows.append((rel, None, None))
    bad = root / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"not really a png" * 10)
    store = Store(tmp_path / "t.duckdb")
    ids = insert_images(store, root, rows)
    # the corrupt file: insert_images would fail to read it, so add its row by hand
    bad_id = int(store.next_ids("image_id_seq", 1)[0])
    store.con.execute("INSERT INTO images (image_id, path, root, content_hash, bytes, width, height, lat_deg, lon_deg) "
                      "VALUES (?, 'bad.png', ?, 'deadbeef', 170, 10, 10, 1.0, 1.0)", [bad_id, str(root)])
    # a query photo of region 1, not in the database
    q = tmp_path / "query.png"
    (lat, lon), sky, ground, ang, fr, hor = REGIONS[1]
    write_photo(q, scene(rng, sky, ground, ang, fr, hor))
    info = {"ids": ids, "gps_ids": ids[:15], "nogps_ids": ids[15:18], "bad_id": bad_id, "query": q,
            "db_path": tmp_path / "t.duckdb"}
    yield store, root, info
    store.close()
