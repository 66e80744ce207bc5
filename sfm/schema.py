"""Schema migrations of the tables the ``sfm`` package writes.

``SFM_MIGRATIONS[i]`` brings the schema to version ``i + 1``; never edit an entry that has
shipped, append a new one. Every adapter and ``read_*`` function of the package calls
:func:`ensure` first, so the tables exist whichever sfm stage runs first.
"""

from __future__ import annotations

SFM_MIGRATIONS: list[str] = [
    # v1: matches, tracks, components, reconstructions and their contents.
    """
    CREATE TABLE matches (
        image_id_a     INTEGER NOT NULL,
        image_id_b     INTEGER NOT NULL,
        n_putative     INTEGER NOT NULL,     -- ratio-test + mutual nearest-neighbour matches
        n_inliers      INTEGER NOT NULL,     -- RANSAC inliers of the chosen model (0 if none)
        verified       BOOLEAN NOT NULL,     -- n_inliers >= min_inliers, a usable model, NFA < max_nfa
        model          VARCHAR NOT NULL,     -- 'E', 'F', 'H' or 'none'
        config         VARCHAR NOT NULL,     -- COLMAP two-view configuration name
        inliers        BLOB,                 -- (K, 2) uint32 feature indexes (a, b); NULL if unverified
        geometry       BLOB,                 -- (3, 3) float64 matrix of ``model`` (E, F or H); NULL if none
        cam_b_from_a   BLOB,                 -- (7,) float64 qw, qx, qy, qz, tx, ty, tz (E only; unit t)
        tri_angle_deg  DOUBLE,               -- median triangulation angle (E only)
        run_id         INTEGER,
        PRIMARY KEY (image_id_a, image_id_b),
        CHECK (image_id_a < image_id_b)
    );
    CREATE TABLE match_errors (
        image_id_a  INTEGER NOT NULL,
        image_id_b  INTEGER NOT NULL,
        reason      VARCHAR NOT NULL,
        noted_at    TIMESTAMP NOT NULL DEFAULT current_timestamp,
        PRIMARY KEY (image_id_a, image_id_b)
    );
    CREATE TABLE tracks (
        track_id     INTEGER NOT NULL,       -- 0..n_tracks-1, consistent tracks only
        image_id     INTEGER NOT NULL,
        feature_idx  INTEGER NOT NULL,       -- row of the image's features.keypoints
        PRIMARY KEY (image_id, feature_idx)
    );
    CREATE TABLE components (
        component_id  INTEGER PRIMARY KEY,   -- 0 = largest
        n_images      INTEGER NOT NULL,
        n_edges       INTEGER NOT NULL,      -- verified, track-consistent pairs inside it
        is_place      BOOLEAN NOT NULL,      -- n_images >= min_component_images
        status        VARCHAR NOT NULL,      -- 'pending', 'done', 'skipped' or 'failed: <reason>'
        n_models      INTEGER NOT NULL DEFAULT 0
    );
    CREATE TABLE image_components (
        image_id      INTEGER PRIMARY KEY,
        component_id  INTEGER NOT NULL
    );
    CREATE TABLE unregistered (
        image_id  INTEGER PRIMARY KEY,
        reason    VARCHAR NOT NULL           -- 'no verified match', 'small component', 'not registered'
    );
    CREATE TABLE reconstructions (
        reconstruction_id    INTEGER PRIMARY KEY,
        component_id         INTEGER NOT NULL,
        mapper               VARCHAR NOT NULL,   -- 'incremental' or 'global'
        n_images             INTEGER NOT NULL,
        n_points3d           INTEGER NOT NULL,
        n_observations       INTEGER NOT NULL,
        mean_reproj_error_px DOUBLE,
        mean_track_length    DOUBLE,
        seconds              DOUBLE,
        -- geo-registration: enu_from_model similarity into the local ENU frame whose origin is
        -- (ref_lat_deg, ref_lon_deg, ref_alt_m); NULL when fewer than 3 GPS photos agree.
        geo_n_gps            INTEGER,            -- registered photos with GPS
        geo_n_inliers        INTEGER,
        geo_rmse_m           DOUBLE,             -- over inliers, camera centre vs GPS
        geo_scale            DOUBLE,
        geo_rotation         BLOB,               -- (4,) float64 qw, qx, qy, qz
        geo_translation      BLOB,               -- (3,) float64 metres
        ref_lat_deg          DOUBLE,
        ref_lon_deg          DOUBLE,
        ref_alt_m            DOUBLE,
        run_id               INTEGER
    );
    CREATE TABLE cameras (
        reconstruction_id  INTEGER NOT NULL,
        image_id           INTEGER NOT NULL,     -- one camera per photo
        model              VARCHAR NOT NULL,     -- COLMAP model name, e.g. SIMPLE_RADIAL
        width              INTEGER NOT NULL,
        height             INTEGER NOT NULL,
        focal_px           DOUBLE NOT NULL,
        cx_px              DOUBLE NOT NULL,      -- COLMAP convention: pixel centres at +0.5
        cy_px              DOUBLE NOT NULL,
        params             BLOB NOT NULL,        -- (P,) float64 COLMAP parameter vector
        has_prior_focal    BOOLEAN NOT NULL,
        PRIMARY KEY (reconstruction_id, image_id)
    );
    CREATE TABLE image_poses (
        reconstruction_id  INTEGER NOT NULL,
        image_id           INTEGER NOT NULL,
        qw DOUBLE NOT NULL, qx DOUBLE NOT NULL, qy DOUBLE NOT NULL, qz DOUBLE NOT NULL,
        tx DOUBLE NOT NULL, ty DOUBLE NOT NULL, tz DOUBLE NOT NULL,  -- cam_from_world
        cx DOUBLE NOT NULL, cy DOUBLE NOT NULL, cz DOUBLE NOT NULL,  -- centre in model frame
        n_points3d         INTEGER NOT NULL,
        lat_deg            DOUBLE,               -- geo-registered camera centre
        lon_deg            DOUBLE,
        alt_m              DOUBLE,
        PRIMARY KEY (reconstruction_id, image_id)
    );
    CREATE TABLE points3d (
        reconstruction_id  INTEGER NOT NULL,
        point3d_id         BIGINT NOT NULL,
        x DOUBLE NOT NULL, y DOUBLE NOT NULL, z DOUBLE NOT NULL,
        r UTINYINT NOT NULL, g UTINYINT NOT NULL, b UTINYINT NOT NULL,
        error_px           DOUBLE NOT NULL,      -- mean reprojection error
        track_id           INTEGER,              -- tracks.track_id it came from
        n_obs              INTEGER NOT NULL,
        PRIMARY KEY (reconstruction_id, point3d_id)
    );
    CREATE TABLE observations (
        reconstruction_id  INTEGER NOT NULL,
        point3d_id         BIGINT NOT NULL,
        image_id           INTEGER NOT NULL,
        feature_idx        INTEGER NOT NULL
    );
    """,
    # v2: components are the parts mapped on their own (connected components split where no
    # photo can be registered across, see sfm.components.split_unbridgeable); this column
    # names the connected component of the image graph that holds each.
    """
    ALTER TABLE components ADD COLUMN graph_component_id INTEGER;
    """,
    # v3: stable ids across reruns. A component that changed (new photos joined it, places
    # merged) keeps the id of the earlier component it overlaps most; until it is mapped again
    # the models of the earlier components it replaces stay, and mapping it replaces them
    # (reusing their reconstruction ids, largest first).
    """
    ALTER TABLE components ADD COLUMN replaces INTEGER[];
    """,
    # v4: tracks without a primary key. Its index held every track element in memory: at
    # 5,000 photos (5.9M elements) rewriting the tracks (delete all, insert all) needed more
    # than DuckDB's memory cap and invalidated the database. A node is one (image, feature)
    # of one connected component, so the builder cannot write a key twice.
    """
    CREATE TABLE tracks_v4 (
        track_id     INTEGER NOT NULL,       -- 0..n_tracks-1, consistent tracks only
        image_id     INTEGER NOT NULL,
        feature_idx  INTEGER NOT NULL        -- row of the image's features.keypoints
    );
    INSERT INTO tracks_v4 SELECT track_id, image_id, feature_idx FROM tracks ORDER BY track_id, image_id;
    DROP TABLE tracks;
    ALTER TABLE tracks_v4 RENAME TO tracks;
    """,
    # v5: each photo's vanishing points, horizon and calibration from its lines
    # (sfm.vanishing); and which focal length prior each reconstructed camera started from.
    """
    CREATE TABLE vanishing_points (
        image_id          INTEGER PRIMARY KEY,
        n_segments        INTEGER NOT NULL,  -- line segments kept (long enough)
        points            BLOB NOT NULL,     -- (K, 5) float64 x, y, w, n_segments, axis per point:
                                             -- w 1: pixels, w 0: a direction; axis 0/1 horizontal,
                                             -- 2 vertical, -1 none
        horizon_a         DOUBLE,            -- a x + b y + c = 0 in pixels, a^2 + b^2 = 1
        horizon_b         DOUBLE,
        horizon_c         DOUBLE,
        focal_px          DOUBLE,            -- from the lines alone; NULL when they do not fix it
        focal_std_px      DOUBLE,            -- its standard error
        cx_px             DOUBLE,            -- principal point (three finite points only)
        cy_px             DOUBLE,
        principal_std_px  DOUBLE,
        rotation          BLOB,              -- (3, 3) float64 cam_from_scene (scene z up); with focal_px
        rotation_std_deg  DOUBLE,
        up_x              DOUBLE,            -- the scene's up in the camera frame (unit; OpenCV axes)
        up_y              DOUBLE,
        up_z              DOUBLE,
        confidence        DOUBLE NOT NULL,   -- share of the segment length the frame explains
        focal_hint_px     DOUBLE,            -- the EXIF focal the vertical used when the lines gave none
        run_id            INTEGER
    );
    CREATE TABLE vanishing_errors (
        image_id  INTEGER PRIMARY KEY,
        reason    VARCHAR NOT NULL,
        noted_at  TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    ALTER TABLE cameras ADD COLUMN focal_prior VARCHAR;  -- 'exif', 'vanishing' or 'none'
    """,
    # v6: browsing (sfm.views, sfm.annotate): each photo's related views, computed after
    # reconstruct; labels on 3D points, kept by the source photo's features (stable across
    # model rebuilds: re-attached through the points' tracks).
    """
    CREATE TABLE related_views (
        reconstruction_id  INTEGER NOT NULL,
        image_id           INTEGER NOT NULL,
        relation           VARCHAR NOT NULL,  -- left, right, up, down, closer, wider, similar
        rank               INTEGER NOT NULL,  -- 0 = best
        other_image_id     INTEGER NOT NULL,
        n_shared           INTEGER NOT NULL,  -- 3D points both observe
        score              DOUBLE NOT NULL,   -- shared / sqrt(n_image * n_other)
        run_id             INTEGER
    );
    CREATE TABLE annotations (
        annotation_id    INTEGER PRIMARY KEY,
        label            VARCHAR NOT NULL,
        source_image_id  INTEGER NOT NULL,
        x0 DOUBLE NOT NULL, y0 DOUBLE NOT NULL, x1 DOUBLE NOT NULL, y1 DOUBLE NOT NULL,  -- file px
        created_at       TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    CREATE TABLE annotation_points (
        annotation_id      INTEGER NOT NULL,
        reconstruction_id  INTEGER NOT NULL,  -- the model the point was in when annotated
        point3d_id         BIGINT NOT NULL,
        track_id           INTEGER,           -- tracks.track_id then (-1: none)
        image_id           INTEGER NOT NULL,  -- the source photo's observation of it: what a
        feature_idx        INTEGER NOT NULL   -- rebuilt model's points are found by
    );
    """,
]


def ensure(store) -> None:
    """Create or upgrade the sfm tables of ``store``.

    A database opened read-only from before v3 is read as it is (only the writers use the
    ``components.replaces`` column); a newer one is refused.
    """
    if getattr(store, "read_only", False) and 2 <= store.check_schema("sfm", SFM_MIGRATIONS) < len(SFM_MIGRATIONS):
        return
    store.ensure_schema("sfm", SFM_MIGRATIONS)
