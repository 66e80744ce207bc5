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


def noisy_world(seed: int, regions: int = 8, places: int = 3, per_place: int = 10, photo_noise: float = 1.0,
                kinds: tuple[str, ...] = ("gist", "tiny", "lab")):
    """A world where single photos are unreliable but regions are consistent (pure, no store).

    Each region has a style (sky and ground colour, stripe angle and frequency, horizon
    height); its places deviate a little from it and every photo a lot (lighting, framing), so
    one nearest neighbour is often from the wrong region while most of the k nearest are right
    -- the situation im2gps's kNN voting is for. Regions are spread around the globe.

    Returns
    -------
    GeoDatabase of every photo, (N,) int place index within its region
    """
    from geoloc.descriptors import describe_image
    from geoloc.stages import GeoDatabase

    rng = np.random.default_rng(seed)
    lat, lon, place, desc = [], [], [], {k: [] for k in kinds}
    n = photo_noise
    for r in range(regions):
        clat, clon = -40 + 80 * rng.random(), -180 + 360 * (r + 0.3 * rng.random()) / regions
        sky, ground = rng.uniform(40, 220, 3), rng.uniform(40, 220, 3)
        ang, fr, hor = rng.uniform(0, 180), rng.uniform(0.03, 0.2), rng.uniform(0.3, 0.7)
        for p in range(places):
            plat, plon = clat + rng.normal(0, 0.5), clon + rng.normal(0, 0.5)
            psky, pgr, pang = sky + rng.normal(0, 12, 3), ground + rng.normal(0, 12, 3), ang + rng.normal(0, 9)
            for _ in range(per_place):
                img = scene(rng, np.clip(psky + rng.normal(0, n * 40, 3), 0, 255),
                            np.clip(pgr + rng.normal(0, n * 40, 3), 0, 255), pang + rng.normal(0, n * 30),
                            fr * np.exp(rng.normal(0, n * 0.5)), float(np.clip(hor + rng.normal(0, n * 0.15), 0.1, 0.9)),
                            w=96, h=72)
                for k, v in describe_image(img, kinds).items():
                    desc[k].append(v)
                lat.append(plat + rng.normal(0, 0.01))
                lon.append(plon + rng.normal(0, 0.01))
                place.append(p)
    ids = np.arange(len(lat), dtype=np.int64)
    return (GeoDatabase(ids, np.array(lat), np.array(lon), np.array(["synthetic"] * len(ids), object),
                        {k: np.array(v, np.float32) for k, v in desc.items()}), np.array(place))


@pytest.fixture(scope="session")
def make_noisy_world():
    """:func:`noisy_world` as a fixture (test modules cannot import conftest)."""
    return noisy_world
