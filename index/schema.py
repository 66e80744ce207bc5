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
    # v3: the visual vocabulary, word assignments, the inverted file (postings, idf).
    """
    CREATE TABLE vocabularies (
        vocab_id     INTEGER PRIMARY KEY,  -- 1: one active vocabulary per database
        n_words      INTEGER NOT NULL,
        dim          INTEGER NOT NULL,     -- 128
        descriptor   VARCHAR NOT NULL,     -- 'rootsift': what the centroids live in
        index_kind   VARCHAR NOT NULL,     -- faiss assignment index: 'flat' or 'hnsw'
        n_train      BIGINT NOT NULL,      -- descriptors sampled for k-means
        n_iter       INTEGER NOT NULL,
        seed         INTEGER NOT NULL,
        inertia      DOUBLE,               -- k-means objective on the sample
        run_id       INTEGER,
        created_at   TIMESTAMP NOT NULL DEFAULT current_timestamp
    );
    CREATE TABLE vocab_words (
        word_id   INTEGER PRIMARY KEY,     -- 0 .. n_words - 1
        centroid  FLOAT[128] NOT NULL      -- RootSIFT space, float32
    );
    CREATE TABLE feature_words (
        image_id  INTEGER PRIMARY KEY,
        n_features INTEGER NOT NULL,
        words     BLOB                     -- (N,) int32: word of each keypoint, in features.keypoints order
    );
    -- No primary key: rows are written in the same transaction as feature_words, one
    -- chunk of images at a time, so a rerun never duplicates them (and an ART index over
    -- billions of postings would cost more memory than the postings).
    CREATE TABLE postings (
        word_id   INTEGER NOT NULL,
        image_id  INTEGER NOT NULL,
        tf        REAL NOT NULL            -- keypoints of the image assigned to the word (raw count)
    );
    CREATE TABLE idf (
        word_id   INTEGER PRIMARY KEY,
        df        INTEGER NOT NULL,        -- images containing the word
        idf       REAL NOT NULL,           -- ln(n_images / df); 0 for stop words and unseen words
        stop      BOOLEAN NOT NULL         -- dropped from scoring (too frequent, Sivic & Zisserman 2003)
    );
    CREATE TABLE bow_images (
        image_id  INTEGER PRIMARY KEY,
        n_words   INTEGER NOT NULL,        -- distinct words
        norm      REAL NOT NULL            -- L2 norm of the weighted tf-idf vector
    );
    """,
    # v4: which queries' neighbour lists are in candidate_pairs (makes `retrieve` resumable).
    """
    CREATE TABLE candidate_queries (
        image_id    INTEGER PRIMARY KEY,   -- its list is merged into candidate_pairs
        state_hash  VARCHAR NOT NULL       -- settings + vocabulary + inverted-file state it was
                                           --   computed with; a rerun with another state redoes all
    );
    """,
    # v5: free-text tags of the photos (Flickr/YFCC-style metadata), from `ingest --tags-csv`.
    """
    CREATE TABLE image_tags (
        image_id  INTEGER NOT NULL,
        tag       VARCHAR NOT NULL,        -- lower-case, one word or token as written in the CSV
        source    VARCHAR NOT NULL,        -- 'csv'
        PRIMARY KEY (image_id, tag)
    );
    """,
    # v6: incremental reruns. What the vocabulary was trained on (its drift test compares new
    # photos with it); the merged neighbour lists the match graph is selected from (kept so a
    # rerun with new photos adds to them instead of querying every photo again); each query's
    # weakest listed score (a new photo scoring above it enters that photo's list).
    """
    -- photos with features when the vocabulary was trained, and their descriptors
    ALTER TABLE vocabularies ADD COLUMN n_images INTEGER;
    ALTER TABLE vocabularies ADD COLUMN n_descriptors BIGINT;
    -- mean squared RootSIFT distance of a sample of their descriptors to the nearest word
    ALTER TABLE vocabularies ADD COLUMN quant_error DOUBLE;
    -- hash of the VocabConfig settings it was built with (drift-test settings left out)
    ALTER TABLE vocabularies ADD COLUMN settings_hash VARCHAR;
    -- score of the query's last listed neighbour, and how many it listed
    ALTER TABLE candidate_queries ADD COLUMN list_min_score DOUBLE;
    ALTER TABLE candidate_queries ADD COLUMN list_len INTEGER;
    -- its pairs have been through the selection of candidate_pairs
    ALTER TABLE candidate_queries ADD COLUMN in_graph BOOLEAN DEFAULT true;
    CREATE TABLE candidate_lists (
        image_id_a  INTEGER NOT NULL,
        image_id_b  INTEGER NOT NULL,
        score       DOUBLE NOT NULL,      -- best of both directions (as candidate_pairs.score)
        rank        INTEGER NOT NULL,     -- best rank of either image in the other's list
        PRIMARY KEY (image_id_a, image_id_b),
        CHECK (image_id_a < image_id_b)
    );
    """,
    # v7: what a query session reads instead of building: the vocabulary's HNSW graph (the
    # assignment index of large vocabularies; query photos' fast word search) and the inverted
    # file's arrays (grouped by word from postings, idf and norms; 0.3 s of every session's
    # start at 1,000 photos, where reading them back takes a few ms).
    """
    -- faiss.serialize_index of an IndexHNSWFlat over the centroids (NULL: built on use)
    ALTER TABLE vocabularies ADD COLUMN assign_index BLOB;
    CREATE TABLE inverted_file (
        block        INTEGER PRIMARY KEY,  -- slots block * 65536 .. (images in image_id order)
        tf_mode      VARCHAR NOT NULL,     -- term-frequency weighting of the norms
        n_postings   BIGINT NOT NULL,      -- rows of postings it was built from (all blocks)
        n_images     INTEGER NOT NULL,     -- rows of bow_images it was built from (all blocks)
        image_ids    BLOB NOT NULL,        -- (n,) int64 of this block
        norms        BLOB NOT NULL,        -- (n,) float32 tf-idf norms
        offsets      BLOB NOT NULL,        -- (n_words + 1,) int64 start of each word's postings
        local_slots  BLOB NOT NULL,        -- (M,) uint16 image slot within the block
        tf           BLOB NOT NULL         -- (M,) uint8 term frequency (clipped at 255)
    );
    """,
    # v8: the Hamming embedding of the vocabulary (a 64-bit signature per feature, issue 13), and
    # one meaning per column of the candidate tables: the v7 score was a tf-idf cosine (in
    # [0, 1]), plus the spatial inliers when the re-rank verified the pair, or, for expansion
    # pairs, the number of shared verified neighbours.
    """
    CREATE TABLE he_projection (
        bit        INTEGER PRIMARY KEY,    -- 0 .. 63
        direction  FLOAT[128] NOT NULL     -- a row of the random orthogonal projection (RootSIFT space)
    );
    CREATE TABLE he_thresholds (
        word_id     INTEGER PRIMARY KEY,
        thresholds  FLOAT[64] NOT NULL     -- the word's median projection on each direction
    );
    -- (N,) uint64 Hamming signatures in features.keypoints order; NULL for a photo assigned
    -- before the vocabulary had an embedding (`placemine retrieve` fills them in)
    ALTER TABLE feature_words ADD COLUMN signatures BLOB;
    ALTER TABLE candidate_pairs ADD COLUMN tfidf DOUBLE DEFAULT 0;       -- tf-idf cosine
    ALTER TABLE candidate_pairs ADD COLUMN n_inliers INTEGER DEFAULT 0;  -- spatial inliers of the re-rank
    ALTER TABLE candidate_pairs ADD COLUMN n_shared INTEGER DEFAULT 0;   -- verified neighbours shared
    ALTER TABLE candidate_lists ADD COLUMN tfidf DOUBLE DEFAULT 0;
    ALTER TABLE candidate_lists ADD COLUMN n_inliers INTEGER DEFAULT 0;
    -- split the old score exactly (the inliers were added only when >= 12, so a score >= 1
    -- is inliers + cosine; an expansion pair's score was the count of shared neighbours)
    UPDATE candidate_pairs SET n_shared = CAST(score AS INTEGER), score = 0 WHERE source = 'expansion';
    UPDATE candidate_pairs SET n_inliers = CAST(floor(score) AS INTEGER), tfidf = score - floor(score)
        WHERE source <> 'expansion' AND score >= 1;
    UPDATE candidate_pairs SET tfidf = score WHERE source <> 'expansion' AND score < 1;
    UPDATE candidate_lists SET n_inliers = CAST(floor(score) AS INTEGER), tfidf = score - floor(score)
        WHERE score >= 1;
    UPDATE candidate_lists SET tfidf = score WHERE score < 1;
    -- the score of a retrieved pair becomes a probability of the same place estimated from what
    -- is stored, the cosine and the inliers (index.retrieval.fuse_scores 'logistic' with the
    -- cosine in place of the embedding's similarity and the FUSION_LOGIT of this release:
    -- -5.733, 0.912, 5.937); `placemine retrieve` redoes the lists with the embedding (their
    -- state hash changed)
    UPDATE candidate_pairs SET score = 1 / (1 + exp(-(-5.733 + 0.912 * ln(greatest(tfidf, 0) + 1e-4)
                                                      + 5.937 * ln(1 + n_inliers))))
        WHERE source = 'retrieval';
    UPDATE candidate_lists SET score = 1 / (1 + exp(-(-5.733 + 0.912 * ln(greatest(tfidf, 0) + 1e-4)
                                                      + 5.937 * ln(1 + n_inliers))));
    """,
    # v9: a photo's keypoints and descriptors in blocks of at most FEATURES_PER_BLOCK features
    # (index.features): a checkpoint pins a vector of rows (2,048) of a BLOB column at once,
    # so a row of ~1 MB (8,192 features) made DuckDB fail to checkpoint the features table
    # under its memory cap past ~900 photos. New photos write NULL into features.keypoints /
    # features.descriptors and their arrays here; earlier rows stay where they are.
    # No primary key (as postings): the blocks are written in the transaction of their
    # features row, and an ART index over millions of blocks would cost memory for nothing.
    """
    CREATE TABLE feature_blocks (
        image_id     INTEGER NOT NULL,
        block        INTEGER NOT NULL,   -- 0, 1, ...: features block * B .. (block + 1) * B - 1
        keypoints    BLOB NOT NULL,      -- (n, 4) float32, as features.keypoints
        descriptors  BLOB NOT NULL       -- (n, 128) uint8, as features.descriptors
    );
    """,
    # v10: an index of feature_blocks by photo. Without one every read of a few photos' blocks
    # scanned the table's vectors and pinned blocks in proportion to the collection: 32 random
    # photos took 0.175 s and 170 MB of DuckDB's buffers at 5,000 synthetic photos against
    # 0.067 s and 57 MB at 1,000 (the match coordinator reads ~90 photos per chunk). Through
    # the index: 0.054 s and 57 MB at 5,000. The index itself is small (5 MB per million rows).
    """
    CREATE INDEX IF NOT EXISTS feature_blocks_image ON feature_blocks (image_id);
    """,
    # v11: who took a photo, where its EXIF says (Artist, BodySerialNumber): distinct
    # photographers tell an event (many people within days) from an object (summarize's
    # place kinds, Quack et al. 2008). Photos ingested before keep NULL.
    """
    ALTER TABLE images ADD COLUMN IF NOT EXISTS artist VARCHAR;
    ALTER TABLE images ADD COLUMN IF NOT EXISTS camera_serial VARCHAR;
    """,
]
