"""Schema migrations of the tables the ``geoloc`` package writes.

``GEOLOC_MIGRATIONS[i]`` brings the schema to version ``i + 1``; never edit an entry that has
shipped, append a new one. Apply with ``store.ensure_schema("geoloc", GEOLOC_MIGRATIONS)``.
"""

GEOLOC_MIGRATIONS: list[str] = [
    # v1: one scene descriptor per (image, kind) and the images that could not be described.
    """
    CREATE TABLE scene_descriptors (
        image_id  INTEGER NOT NULL,    -- images.image_id
        kind      VARCHAR NOT NULL,    -- 'gist' (4x4 grid), 'gist_5x5', 'tiny', 'lab',
                                       --   'texton', 'lines' (see geoloc.descriptors.KINDS)
        dims      INTEGER NOT NULL,    -- length of the vector
        vector    BLOB NOT NULL,       -- (dims,) float32 little-endian; histograms sum to 1,
                                       --   the tiny image has zero mean and unit norm
        run_id    INTEGER,             -- runs.run_id of the describe run that wrote it
        PRIMARY KEY (image_id, kind)
    );
    CREATE TABLE scene_descriptor_errors (
        image_id  INTEGER PRIMARY KEY,
        reason    VARCHAR NOT NULL,
        noted_at  TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    """,
    # v2: the uncertainty calibration of a geolocation database (``describe`` stores the
    # default settings' one), so `geolocate` and `query` read it instead of locating hundreds
    # of held-out photos on every start.
    """
    CREATE TABLE uncertainty_calibrations (
        calibration_key VARCHAR PRIMARY KEY,  -- geoloc.stages.calibration_key: what it was computed
                                              --   from (database rows, positions, descriptors,
                                              --   verified links) and with which settings
        settings_hash   VARCHAR NOT NULL,     -- config_hash of the GeolocConfig: one row per setting
        photos          INTEGER NOT NULL,     -- calibration photos (each located from the others)
        places          INTEGER NOT NULL,     -- distinct 25 km cells of those photos
        method          BLOB NOT NULL,        -- (photos,) uint8 index into geoloc.calibrate.METHODS
        evidence        BLOB NOT NULL,        -- (photos,) float64, the answering level's evidence
        error_km        BLOB NOT NULL,        -- (photos,) float64, great-circle error of the answer
        lat_deg         BLOB NOT NULL,        -- (photos,) float64, the photos' true positions
        lon_deg         BLOB NOT NULL,
        seconds         DOUBLE,               -- time the calibration took
        run_id          INTEGER,              -- runs.run_id of the run that stored it
        created_at      TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    """,
]
