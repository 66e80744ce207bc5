"""The stages of ``placemine index``, each described once.

Every stage is one :class:`StageSpec` in :data:`STAGES`, in pipeline order. Everything that
knows about stages reads this list: the pipeline (:func:`placemine.pipeline.run_pipeline`:
which stages, in which order, with which config), ``placemine index`` (its ``--until`` /
``--skip`` names and the settings it forwards, ``index_options``), the stage commands (their
options are generated from ``config`` and its ``parts``; a stage without a hand-written
command gets a generated one) and ``placemine stats`` (each stage's tables and last run).

Importing this module imports no stage package (``placemine --help`` stays fast and a stage
runs in a process of its own without the others' libraries): ``config``, ``run`` and
``chunks`` name ``module:attribute`` and are loaded on use. A stage that cannot load (its
module missing, a name misspelt, an import error inside it) is a :class:`StageLoadError`,
never silently left out.

Adding a stage
--------------
Write the stage in its package as the design says (a frozen config dataclass whose fields
are :func:`index.config.setting` s, a pure per-item task, a writer into the tables its
package's schema creates), then add **one entry** here, where it runs in the pipeline::

    StageSpec("sharpness", "sharpness of every photo",
              config="geoloc.sharpness:SharpnessConfig",
              needs=("images",), writes=("sharpness", "sharpness_errors"),
              chunks="geoloc.sharpness:sharpness_chunks", task="geoloc.sharpness:sharpness_of")

``chunks(store, cfg, run) -> index.stage.Chunks`` returns the run's todo, task and writer;
the runner (:func:`index.stage.run_chunked`) does the rest inside ``store.run(name, cfg)``.
That entry alone puts the stage into ``placemine index``, gives it a ``placemine sharpness``
command with one option per setting (plus ``--workers``, ``--dask``, ``--json``), its
``--until`` / ``--skip`` name, and its tables and runs in ``placemine stats``. A stage that needs more than one chunked loop (a check before, a
summary after) names an adapter in ``run`` instead: ``run(store, cfg, ctx) -> counts`` with
``ctx`` a :class:`StageContext` (see :mod:`placemine.stages`). A stage with options of its
own beyond its config (``--redo``, ``--html``) keeps a hand-written command and names its
module in ``command``; it still takes its options from :func:`placemine.commands.options.
stage_options`. ``tests/placemine/test_registry.py`` checks every entry: its config
generates its command's options, its tables exist in their owners' schemas and are the ones
it writes, what it needs is written by a stage before it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any


class StageLoadError(RuntimeError):
    """A registered stage whose module, config class or function cannot be loaded."""


def load_target(stage: str, target: str) -> Any:
    """``module:attribute`` of stage ``stage``, imported (:class:`StageLoadError` otherwise)."""
    mod_name, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as e:
        raise StageLoadError(f"stage {stage}: cannot load {target} ({type(e).__name__}: {e})") from e


@dataclass(frozen=True)
class Part:
    """A field of a stage's config that is a config of its own, with its own options.

    ``SummarizeConfig.canonical`` is a :class:`summarize.canonical.CanonicalConfig`: its
    options are generated with the prefix ``canonical__`` (the command's parameter names;
    the flags stay ``--max-views``).

    Parameters
    ----------
    field : str
        The field of the stage's config.
    config : str
        ``module:Class`` of the part's config.
    only, exclude : tuple of str
        Which of its settings are options (default: all).
    """

    field: str
    config: str
    only: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ()


@dataclass(frozen=True)
class StageSpec:
    """One stage, described once.

    Parameters
    ----------
    name : str
        The stage's name: in ``runs.stage``, ``--until`` / ``--skip`` and (unless
        ``command_name``) its command's name.
    help : str
        One line for listings.
    config : str
        ``module:Class`` of its frozen config dataclass: the one source of its settings'
        defaults, checks and options.
    needs : tuple of str
        The tables it reads that earlier stages write (its inputs).
    writes : tuple of str
        The tables it writes, each created by its owner's schema.
    run : str, optional
        ``module:function``, the adapter ``run(store, cfg, ctx) -> counts``.
    chunks : str, optional
        ``module:function``, ``chunks(store, cfg, run) -> index.stage.Chunks``: a stage
        whose whole run is one chunked loop (its todo, per-item task and writer), run by
        :func:`index.stage.run_chunked`. Exactly one of ``run`` and ``chunks``.
    task : str, optional
        ``module:function``, the pure per-item task the stage hands the runner (what runs
        in worker processes or on Dask); None for a stage that does not run in chunks. The
        registry test checks it is the task the runner gets.
    parts : tuple of Part
        Fields of ``config`` that are configs with their own options.
    index_options : tuple of str
        Settings ``placemine index`` forwards to this stage (``field`` or ``part.field``);
        the others keep their defaults there.
    index_help : tuple of (str, str)
        Field -> help text where ``placemine index`` says it differently.
    build : str, optional
        ``module:function`` ``build(opts, prefix) -> config`` when the command's options do
        not map onto the config field by field (``retrieve``).
    command : str, optional
        The ``placemine.commands`` module of its hand-written command; None: generated.
    command_name : str, optional
        Its command's name when that is not ``name`` (``placemine vanishing PHOTO`` is
        another command: the stage's is ``vanishing-points``).
    unreached : str, optional
        ``module:function``, ``unreached(store, cfg) -> (N,) int64``: the photos the stage has
        not reached, those done and those with a recorded error left out (what a rerun would
        do): none once it has run. `placemine index` ends by asking every stage it ran.
    """

    name: str
    help: str
    config: str
    needs: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    run: str | None = None
    chunks: str | None = None
    task: str | None = None
    parts: tuple[Part, ...] = ()
    index_options: tuple[str, ...] = ()
    index_help: tuple[tuple[str, str], ...] = ()
    build: str | None = None
    command: str | None = None
    command_name: str | None = None
    unreached: str | None = None

    def __post_init__(self) -> None:
        if (self.run is None) == (self.chunks is None):
            raise ValueError(f"stage {self.name}: give exactly one of run and chunks")

    @property
    def cli_name(self) -> str:
        """The name of the stage's command."""
        return self.command_name or self.name

    def config_class(self) -> type:
        """The config dataclass (imports its module)."""
        return load_target(self.name, self.config)

    def part_classes(self) -> dict[str, type]:
        """Part field -> its config dataclass."""
        return {p.field: load_target(self.name, p.config) for p in self.parts}

    def load(self) -> Any:
        """The callable that runs the stage: ``run`` or ``chunks`` (imports its module)."""
        return load_target(self.name, self.run or self.chunks)

    def load_all(self) -> None:
        """Load everything the stage names (raises :class:`StageLoadError`)."""
        self.config_class()
        self.part_classes()
        self.load()
        self.builder()
        if self.task:
            load_target(self.name, self.task)
        self.unreached_reader()

    def unreached_reader(self) -> Any:
        """The ``unreached`` function, or None."""
        return load_target(self.name, self.unreached) if self.unreached else None

    def builder(self) -> Any:
        """The ``build`` function, or None."""
        return load_target(self.name, self.build) if self.build else None


@dataclass(frozen=True)
class StageContext:
    """What a stage gets besides its config: the photos folder and where its tasks run.

    Parameters
    ----------
    photos : str, optional
        The folder ``placemine index`` was given (None: reuse what is ingested).
    workers, dask_address : see :class:`index.executor.Executor`
    progress : bool or callable
        See :class:`index.stage.ProgressBar`.
    """

    photos: str | None = None
    workers: int | None = None
    dask_address: str | None = None
    progress: Any = False

    def execution(self, **kw: Any) -> Any:
        """The :class:`index.stage.Execution` of these settings (``kw`` overrides)."""
        from index.stage import Execution

        return Execution(**{"workers": self.workers, "dask_address": self.dask_address,
                            "progress": self.progress, **kw})


STAGES: list[StageSpec] = [
    StageSpec("ingest", "walk the folder, read EXIF", config="index.ingest:IngestConfig",
              writes=("images", "image_paths", "image_tags", "ingest_errors"),
              run="placemine.stages:stage_ingest", task="index.photofiles:probe_file", command="core"),
    StageSpec("extract", "SIFT features", config="index.features:ExtractConfig",
              needs=("images",), writes=("features", "feature_blocks", "feature_errors"),
              run="placemine.stages:stage_extract", task="index.features:_extract_task", index_options=("max_image_size", "max_features"),
              command="index", unreached="index.features:images_not_extracted"),
    StageSpec("vanishing-points", "vanishing points, horizon and focal length from each photo's lines",
              config="sfm.vanishing:VanishingConfig", needs=("images",),
              writes=("vanishing_points", "vanishing_errors"), chunks="sfm.vanishing_stage:vanishing_chunks",
              task="sfm.vanishing_stage:_vanishing_task",
              command="photo", unreached="sfm.vanishing_stage:images_not_vanished"),
    StageSpec("vocab", "visual vocabulary (faiss k-means)", config="index.vocab_settings:VocabConfig",
              needs=("features",), writes=("vocabularies", "vocab_words", "he_projection", "he_thresholds"),
              run="placemine.stages:stage_vocab", index_options=("n_words",), command="index"),
    StageSpec("retrieve", "TF-IDF retrieval, candidate pairs", config="index.pairs:PairsConfig",
              needs=("features",),
              writes=("feature_words", "bow_images", "postings", "idf", "inverted_file", "candidate_lists",
                      "candidate_queries", "candidate_pairs"),
              run="placemine.stages:stage_retrieve", task="index.pairs:_query_batch",
              parts=(Part("bow", "index.bow:BowConfig", exclude=("chunk_images",)),
                     Part("retrieval", "index.retrieval:RetrieveConfig",
                          only=("shortlist", "spatial", "min_spatial_inliers", "max_word_occurrence", "tol_frac",
                                "max_hypotheses", "cache_images", "seed", "hamming", "fusion", "inlier_spread"))),
              index_options=("k",),
              index_help=(("k", "Candidate pairs per photo on average (the match graph's budget)."),),
              build="placemine.commands.index:pairs_config", command="index",
              unreached="index.pair_store:images_not_queried"),
    StageSpec("match", "matching + RANSAC verification", config="sfm.match:MatchConfig",
              needs=("candidate_pairs", "features"), writes=("matches", "match_errors"),
              run="placemine.stages:stage_match", task="sfm.verify:match_group", command="sfm",
              unreached="sfm.match:images_not_matched"),
    StageSpec("tracks", "tracks (union-find)", config="sfm.tracks:TrackConfig",
              needs=("matches",), writes=("tracks",),
              run="placemine.stages:stage_tracks", command="sfm"),
    StageSpec("reconstruct", "one model per component, geo-registered", config="sfm.reconstruct:ReconstructConfig",
              needs=("matches", "tracks"),
              writes=("components", "image_components", "unregistered", "reconstructions", "cameras",
                      "image_poses", "points3d", "observations"),
              run="placemine.stages:stage_reconstruct", task="sfm.reconstruct:_reconstruct_task",
              index_options=("mapper", "camera_sharing"),
              command="sfm", unreached="sfm.reconstruct:images_not_placed"),
    StageSpec("related", "related views of every registered photo (left, right, up, down, closer, wider, similar)",
              config="sfm.views:RelatedConfig", needs=("image_poses", "points3d", "observations"),
              writes=("related_views",), run="placemine.stages:stage_related", command_name="related-views"),
    StageSpec("summarize", "canonical views, ranked places, GPS clusters", config="summarize.stage:SummarizeConfig",
              needs=("images", "components"),
              writes=("view_clusters", "canonical_views", "place_summaries", "geo_clusters",
                      "image_geo_clusters", "summarize_state", "place_kinds"),
              run="placemine.stages:stage_summarize", task="summarize.stage:summarize_place_work",
              parts=(Part("canonical", "summarize.canonical:CanonicalConfig"),
                     Part("tags", "summarize.tags:TagConfig"), Part("kinds", "summarize.kinds:KindConfig")),
              index_options=("rank_by", "canonical.max_views", "tags.top_k"), command="summarize"),
    StageSpec("orbits", "orbits and panoramas: photos circling a point of interest, photos turning on one spot",
              config="summarize.orbits:OrbitsConfig", needs=("image_poses", "points3d", "observations"),
              writes=("capture_groups", "capture_group_members", "capture_group_models"),
              run="placemine.stages:stage_orbits",
              command_name="find-orbits"),
    StageSpec("describe", "scene descriptors for geolocation", config="geoloc.stages:DescribeConfig",
              needs=("images",), writes=("scene_descriptors", "scene_descriptor_errors", "uncertainty_calibrations"),
              run="placemine.stages:stage_describe", task="geoloc.stages:describe_file", command="geoloc",
              unreached="geoloc.stages:images_not_described"),
]


def stage_names() -> list[str]:
    """The registered stages' names, in pipeline order."""
    return [s.name for s in STAGES]


def get_stage(name: str) -> StageSpec:
    """The registered stage ``name`` (KeyError naming the stages otherwise)."""
    for s in STAGES:
        if s.name == name:
            return s
    raise KeyError(f"unknown stage {name!r}; stages: {', '.join(stage_names())}")


def writer_of(table: str) -> StageSpec | None:
    """The registered stage that writes ``table`` (the first one), or None."""
    return next((s for s in STAGES if table in s.writes), None)


def generated_stages() -> list[StageSpec]:
    """The registered stages without a hand-written command (``placemine.commands.stages``
    makes theirs)."""
    return [s for s in STAGES if s.command is None]


def command_help(spec: StageSpec) -> str:
    """A generated stage command's help (also what ``placemine --help`` lists unimported)."""
    return f"{spec.help[:1].upper()}{spec.help[1:]} (the {spec.name} stage; resumable)."
