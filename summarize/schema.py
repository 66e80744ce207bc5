"""Schema migrations of the tables the ``summarize`` package writes.

``SUMMARIZE_MIGRATIONS[i]`` brings the schema to version ``i + 1``; never edit an entry that
has shipped, append a new one. Apply with :func:`ensure`.

The column names of ``view_clusters``, ``canonical_views``, ``place_summaries``,
``geo_clusters``, ``image_geo_clusters``, ``timelapses``, ``timelapse_frames``,
``capture_groups``, ``capture_group_members``, ``capture_group_models`` and ``place_kinds`` are
a contract (the explorer and checks read them).
"""

from __future__ import annotations

SUMMARIZE_MIGRATIONS: list[str] = [
    # v1: canonical views, view clusters, place summaries, geo clusters.
    """
    CREATE TABLE view_clusters (
        image_id            INTEGER PRIMARY KEY,  -- every photo of a place (component, >= 3 photos)
        component_id        INTEGER NOT NULL,
        canonical_image_id  INTEGER NOT NULL,     -- the canonical view it is most similar to
        similarity          DOUBLE NOT NULL       -- cosine of their visibility vectors, [0, 1]
    );
    CREATE TABLE canonical_views (
        component_id  INTEGER NOT NULL,
        rank          INTEGER NOT NULL,           -- 1 = largest view cluster
        image_id      INTEGER NOT NULL,
        cluster_size  INTEGER NOT NULL,           -- photos in its view cluster (itself included)
        gain          DOUBLE NOT NULL,            -- greedy gain in E(C) when it was chosen
        PRIMARY KEY (component_id, rank)
    );
    CREATE TABLE place_summaries (
        component_id         INTEGER PRIMARY KEY,
        rank                 INTEGER,             -- 1 = the place most photographers took (docs/summarize.md)
        n_photos             INTEGER NOT NULL,
        n_days               INTEGER NOT NULL,    -- distinct dates of EXIF taken_at
        n_cameras            INTEGER NOT NULL,    -- distinct EXIF make + model
        n_sessions           INTEGER NOT NULL,    -- distinct (date, camera): photographer proxy
        n_registered         INTEGER NOT NULL,    -- photos with a pose in a model
        n_canonical          INTEGER NOT NULL,
        lat_deg              DOUBLE,              -- geo-registered centre, else median GPS
        lon_deg              DOUBLE,
        location_source      VARCHAR,             -- 'model', 'gps' or NULL
        landmark_cluster_id  INTEGER,             -- geo_clusters (scale 'landmark') holding most photos
        city_cluster_id      INTEGER,             -- geo_clusters (scale 'city')
        tags                 VARCHAR[],           -- most distinctive first
        tag_scores           DOUBLE[],
        state_hash           VARCHAR NOT NULL     -- inputs + settings it was computed from
    );
    CREATE TABLE geo_clusters (
        scale         VARCHAR NOT NULL,           -- 'landmark' or 'city'
        cluster_id    INTEGER NOT NULL,           -- 0 = most photos
        lat_deg       DOUBLE NOT NULL,            -- the mean-shift mode
        lon_deg       DOUBLE NOT NULL,
        n_photos      INTEGER NOT NULL,
        radius_m      DOUBLE NOT NULL,            -- median distance of its photos to the mode
        bandwidth_km  DOUBLE NOT NULL,
        tags          VARCHAR[],
        tag_scores    DOUBLE[],
        PRIMARY KEY (scale, cluster_id)
    );
    CREATE TABLE image_geo_clusters (
        image_id    INTEGER NOT NULL,             -- photos with GPS (EXIF or --gps-csv)
        scale       VARCHAR NOT NULL,
        cluster_id  INTEGER NOT NULL,
        PRIMARY KEY (image_id, scale)
    );
    CREATE TABLE summarize_state (
        key         VARCHAR PRIMARY KEY,          -- 'geo', 'final'
        state_hash  VARCHAR NOT NULL
    );
    """,
    # v2: time-lapses of viewpoint clusters (summarize.timelapse_stage, `placemine timelapse`):
    # one row per time-lapse, one per frame. Files are paths as written (the PNG frames and
    # the video under the command's --out folder).
    """
    CREATE TABLE timelapses (
        timelapse_id        INTEGER PRIMARY KEY,
        component_id        INTEGER NOT NULL,     -- the place
        view_cluster        INTEGER NOT NULL,     -- canonical_views.rank of its reference
        reference_image_id  INTEGER NOT NULL,     -- the canonical view: frames are in its pixels
        n_frames            INTEGER NOT NULL,
        taken_from          TIMESTAMP NOT NULL,   -- first and last frame's EXIF taken_at
        taken_to            TIMESTAMP NOT NULL,
        width               INTEGER NOT NULL,     -- frame size, px
        height              INTEGER NOT NULL,
        fps                 DOUBLE NOT NULL,
        median_window       INTEGER NOT NULL,     -- frames of the sliding median ("window" is reserved)
        frames_dir          VARCHAR NOT NULL,
        video_file          VARCHAR NOT NULL,     -- animated WebP
        run_id              INTEGER
    );
    CREATE TABLE timelapse_frames (
        timelapse_id  INTEGER NOT NULL,
        frame         INTEGER NOT NULL,           -- 0 = earliest
        image_id      INTEGER NOT NULL,
        taken_at      TIMESTAMP NOT NULL,
        file          VARCHAR NOT NULL,           -- the frame's PNG
        warp          VARCHAR NOT NULL,           -- 'identity', 'homography' or 'piecewise-affine'
        n_points      INTEGER NOT NULL,           -- correspondences with the reference it was fitted to
        residual_px   DOUBLE NOT NULL,            -- median alignment residual, frame px
        PRIMARY KEY (timelapse_id, frame)
    );
    """,
    # v3: orbits and panoramas (summarize/orbits.py), members in order.
    """
    CREATE TABLE capture_groups (
        group_id           INTEGER PRIMARY KEY,
        kind               VARCHAR NOT NULL,      -- 'orbit' or 'panorama'
        reconstruction_id  INTEGER NOT NULL,      -- the model its cameras are in
        component_id       INTEGER NOT NULL,      -- the place
        n_photos           INTEGER NOT NULL,
        span_deg           DOUBLE NOT NULL,       -- orbit: azimuths around the point; panorama: headings
        x                  DOUBLE NOT NULL,       -- orbit: the point of interest; panorama: the spot
        y                  DOUBLE NOT NULL,       --   (the model's frame)
        z                  DOUBLE NOT NULL,
        radius             DOUBLE,                -- orbit: median camera distance to the point; panorama NULL
        run_id             BIGINT
    );
    CREATE TABLE capture_group_members (
        group_id   INTEGER NOT NULL,
        position   INTEGER NOT NULL,              -- 0, 1, ... along the arc or the turn
        image_id   INTEGER NOT NULL,
        angle_deg  DOUBLE NOT NULL,               -- azimuth (orbit) / heading (panorama) from position 0
        PRIMARY KEY (group_id, position)
    );
    CREATE TABLE capture_group_models (           -- the models searched (none found is an answer too)
        reconstruction_id  INTEGER PRIMARY KEY,
        n_photos           INTEGER NOT NULL,      -- registered photos examined
        n_orbits           INTEGER NOT NULL,
        n_panoramas        INTEGER NOT NULL,
        run_id             BIGINT
    );
    """,
    # v4: object or event of every place and landmark-scale GPS cluster, with the evidence
    # (summarize/kinds.py, Quack et al. 2008); rewritten whole by every summarize run.
    """
    CREATE TABLE place_kinds (
        scope                 VARCHAR NOT NULL,   -- 'place' (id: component_id) or 'landmark'
                                                  --   (id: geo_clusters.cluster_id at scale 'landmark')
        id                    INTEGER NOT NULL,
        kind                  VARCHAR NOT NULL,   -- 'object' or 'event'
        n_photos              INTEGER NOT NULL,
        n_dated               INTEGER NOT NULL,   -- with an EXIF taken_at
        window_share          DOUBLE,             -- dated photos in the densest window / n_dated (NULL: none dated)
        window_start          TIMESTAMP,          -- its first photo's time
        window_photos         INTEGER NOT NULL,
        n_days                INTEGER NOT NULL,   -- distinct dates
        n_photographers       INTEGER NOT NULL,   -- distinct EXIF Artist, else serial, else make + model
        window_photographers  INTEGER NOT NULL,   -- of those, inside the window
        event_tags            VARCHAR[],          -- tags that speak of an event, most frequent first
        event_tag_share       DOUBLE NOT NULL,    -- photos carrying one / n_photos
        PRIMARY KEY (scope, id)
    );
    """,
]


def ensure(store) -> None:
    """Create or upgrade the summarize tables of ``store``."""
    store.ensure_schema("summarize", SUMMARIZE_MIGRATIONS)


def ready(store) -> bool:
    """Whether the summarize tables exist (a read-only store is never upgraded).

    Raises
    ------
    index.store.SchemaTooNewError
        When the database holds a summarize schema newer than this code knows (every reader
        calls this first, so a newer database is refused rather than misread).
    """
    if store.check_schema("summarize", SUMMARIZE_MIGRATIONS) < len(SUMMARIZE_MIGRATIONS):
        if store.read_only:
            return False
        ensure(store)
    return True
