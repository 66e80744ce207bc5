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
]
