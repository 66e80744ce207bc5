"""Schema migrations of the tables the ``index`` package writes.

``INDEX_MIGRATIONS[i]`` brings the schema to version ``i + 1``; never edit an entry that has
shipped, append a new one.
"""

INDEX_MIGRATIONS: list[str] = [
    # v1: images, their paths, ingest errors.
    """
    CREATE SEQUENCE IF NOT EXISTS image_id_seq START 1;
    CREATE TABLE images (
        image_id      INTEGER PRIMARY KEY,
        path          VARCHAR NOT NULL,         -- first path seen, relative to root
        root          VARCHAR NOT NULL,         -- absolute folder the path is relative to
        content_hash  VARCHAR NOT NULL UNIQUE,  -- blake2b-160 of the file bytes
        bytes         BIGINT NOT NULL,
        format        VARCHAR,                  -- JPEG, PNG, TIFF, WEBP
        width         INTEGER NOT NULL,         -- after EXIF orientation
        height        INTEGER NOT NULL,
        orientation   SMALLINT,                 -- EXIF orientation tag 1..8
        lat_deg       DOUBLE,
        lon_deg       DOUBLE,
        alt_m         DOUBLE,
        gps_source    VARCHAR,                  -- 'exif' or 'csv'
        taken_at      TIMESTAMP,
        focal_mm      DOUBLE,
        focal_35mm    DOUBLE,
        focal_px      DOUBLE,                   -- in pixels of the oriented image
        make          VARCHAR,
        model         VARCHAR,
        ingested_at   TIMESTAMP NOT NULL DEFAULT current_timestamp,
        UNIQUE (root, path)
    );
    CREATE TABLE image_paths (
        image_id  INTEGER NOT NULL,
        path      VARCHAR NOT NULL,
        root      VARCHAR NOT NULL,
        PRIMARY KEY (root, path)
    );
    CREATE TABLE ingest_errors (
        root       VARCHAR NOT NULL,
        path       VARCHAR NOT NULL,
        reason     VARCHAR NOT NULL,
        bytes      BIGINT,
        noted_at   TIMESTAMP NOT NULL DEFAULT current_timestamp,
        PRIMARY KEY (root, path)
    );
    """,
    # v2: local features and the pruned match graph (the contract between index and sfm).
    """
    CREATE TABLE features (
        image_id       INTEGER PRIMARY KEY,
        n_features     INTEGER NOT NULL,     -- 0 for an image where nothing was found
        keypoints      BLOB,                 -- (N, 4) float32: x_px, y_px, scale_px, orientation_rad
                                             --   in the oriented full-resolution image
        descriptors    BLOB,                 -- (N, 128) uint8 SIFT (not RootSIFT)
        extract_scale  DOUBLE NOT NULL,      -- processed / original pixels
        extractor      VARCHAR NOT NULL,     -- e.g. 'opencv-sift', 'pycolmap-sift'
        run_id         INTEGER
    );
    CREATE TABLE feature_errors (
        image_id  INTEGER PRIMARY KEY,
        reason    VARCHAR NOT NULL,
        noted_at  TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    CREATE TABLE candidate_pairs (
        image_id_a  INTEGER NOT NULL,
        image_id_b  INTEGER NOT NULL,
        score       DOUBLE NOT NULL,      -- retrieval similarity (higher is more similar)
        rank        INTEGER NOT NULL,     -- best rank of either image in the other's list (1 = top)
        source      VARCHAR NOT NULL,     -- 'retrieval' or 'exhaustive'
        PRIMARY KEY (image_id_a, image_id_b),
        CHECK (image_id_a < image_id_b)
    );
    """,
]
