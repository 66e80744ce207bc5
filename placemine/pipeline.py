"""The pipeline behind `placemine index`: every registered stage in order, each resumable.

The stages, their order and their configs' classes come from :mod:`placemine.registry`; a
stage is its adapter (:mod:`placemine.stages`) or its chunks on the stage runner
(:func:`run_stage`). The stages skip work already stored, so rerunning the pipeline after a
crash resumes where it stopped. Every stage to run is loaded before the first one starts: one
that cannot load is a :class:`placemine.registry.StageLoadError`, not a stage left out.
`placemine index` runs each stage in a process of its own (:func:`run_pipeline` with
``isolate``), so what one stage leaves in memory does not weigh on the next.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from index.store import Store
from placemine import registry
from placemine.registry import StageContext, StageSpec
from placemine.stages import NoPhotosError

__all__ = ["NoPhotosError", "PipelineOptions", "StageProcessError", "run_pipeline", "run_stage", "unreached_photos"]


def run_stage(store: Store, spec: StageSpec, cfg: Any, ctx: StageContext) -> dict:
    """Run one registered stage with its config: its adapter, or its chunks on the runner.

    A ``chunks`` stage runs inside ``store.run(spec.name, cfg)`` (its ``runs`` row) through
    :func:`index.stage.run_chunked`; its counts are the writer's, plus ``seconds``.
    """
    fn = spec.load()
    if spec.run is not None:
        return fn(store, cfg, ctx) or {}
    from index.stage import run_chunked

    t0 = time.perf_counter()
    with store.run(spec.name, cfg) as run:
        run_chunked(store, run, fn(store, cfg, run), ctx.execution())
        run.counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(run.counts)


def release_memory(store: Store | None = None) -> None:
    """Give the memory a finished stage freed back to the system.

    glibc keeps freed heap pages (a stage's arrays, Arrow buffers, pickled results from the
    workers) in its arenas, so without this the coordinator's resident size after a stage is
    its peak so far and each stage's peak adds to the ones before; ``malloc_trim`` returns
    them. A no-op where the C library has no ``malloc_trim`` (musl, macOS). With ``store``,
    DuckDB's cached blocks go too (:meth:`index.store.Store.release_cache`).
    """
    import gc

    if store is not None:
        store.release_cache()
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim``, or None (looked up once: ``find_library`` runs ldconfig)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def unreached_photos(store: Store, report: dict, configs: dict[str, Any] | None = None) -> dict[str, list[int]]:
    """The photos that a stage of ``report`` (what :func:`run_pipeline` returned) ran for
    and did not reach, without a recorded error: ``{stage: image ids}``, stages with none
    left out. A stage skipped (``--skip``, or one that said why it did nothing) is not asked.

    After a whole run every stage has reached every photo; a photo missing means the
    database changed under the run (another writer) or a stage lost work.
    """
    out = {}
    for spec in registry.STAGES:
        counts = report.get(spec.name)
        if spec.unreached is None or counts is None or isinstance(counts.get("skipped"), str):
            continue
        ids = spec.unreached_reader()(store, (configs or {}).get(spec.name))
        if len(ids):
            out[spec.name] = [int(i) for i in ids]
    return out


class StageProcessError(RuntimeError):
    """A stage's own process ended without a result (killed, out of memory)."""


# How long a stage process may take to stop after a stop signal (commit the chunk that
# finished, record its run ``interrupted``, end its workers) before it is killed. Its Python
# handler runs between bytecodes: a long C call (faiss k-means) delays it.
STOP_GRACE_S = 10.0


def _stage_child(db_path: str, spec: StageSpec, cfg: Any, ctx: StageContext, conn) -> None:
    """Body of a stage's own process: open the database, run the stage, send back
    ``("ok", counts)`` or ``("error", exception)`` (with the stage's traceback as a note).

    It dies with the coordinator (:func:`index.processes.die_with_parent`) and takes Ctrl-C,
    SIGTERM and SIGHUP as an interrupt; it started with them blocked, so one that came while
    it was importing is delivered now, to that handler."""
    import traceback

    from index.processes import die_with_parent, interrupt_on_signals, unblock_stop_signals

    die_with_parent()
    interrupt_on_signals()
    name = spec.name
    try:
        unblock_stop_signals()
        with Store(db_path, inherit_lock=True) as store:  # under the coordinator's writer lock
            out = run_stage(store, spec, cfg, ctx)
        conn.send(("ok", out))
    except BaseException as e:  # noqa: BLE001 - every ending goes back to the caller, Ctrl-C too
        e.add_note(f"(in the process of the {name} stage)\n" + "".join(traceback.format_exception(e)))
        try:
            conn.send(("error", e))
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            conn.send(("error", RuntimeError(f"{name}: {type(e).__name__}: {e}")))
    finally:
        conn.close()


def _run_isolated(store: Store, spec: StageSpec, cfg: Any, ctx: StageContext) -> dict:
    """Run stage ``spec`` in a fresh process (spawned: a new interpreter, nothing inherited
    but the arguments) while ``store`` lends it the database file; ``store`` is connected
    again however the stage ends.

    Interrupted (Ctrl-C, SIGTERM, SIGHUP: :class:`index.processes.Interrupted`), the
    coordinator passes the interrupt on to the stage process (a SIGTERM sent to the
    coordinator alone reaches nothing else), which commits what finished and records its run
    ``interrupted``; after :data:`STOP_GRACE_S` it is killed and its run marked so here."""
    import multiprocessing
    import signal

    from index.processes import start_resource_tracker, stop_signals_blocked

    name = spec.name
    mp = multiprocessing.get_context("spawn")
    recv, send = mp.Pipe(duplex=False)
    store.lend()  # the file, not the writer lock: no other writer gets in between two stages
    killed = False
    try:
        proc = mp.Process(target=_stage_child, args=(str(store.path), spec, cfg, ctx, send), name=f"placemine-{name}")
        start_resource_tracker()
        with stop_signals_blocked():  # the child starts with them blocked
            proc.start()
        send.close()  # the child's end only: EOF when it dies
        try:
            kind, value = recv.recv()
        except EOFError:
            proc.join()
            raise StageProcessError(f"the {name} stage's process ended without a result (exit code "
                                    f"{proc.exitcode}); rerun to resume") from None
        except KeyboardInterrupt:
            if proc.is_alive():  # it ignores a second one (a Ctrl-C reached it too)
                with contextlib.suppress(OSError):
                    os.kill(proc.pid, signal.SIGINT)
            proc.join(timeout=STOP_GRACE_S)
            if proc.is_alive():
                proc.kill()  # SIGKILL: pycolmap's SIGTERM handler would print a stack trace
                killed = True
            raise
        finally:
            proc.join()
            recv.close()
    finally:
        store.reopen()
        if killed:
            store.interrupt_stale_runs()
    if kind == "error":
        raise value
    return value


@dataclass(frozen=True)
class PipelineOptions:
    """How :func:`run_pipeline` runs (its keyword arguments).

    Parameters
    ----------
    gps_csv, tags_csv : str, optional
        The ingest stage's CSVs (its :class:`index.ingest.IngestConfig` fields, when
        ``configs`` has no ``ingest`` entry).
    until : str, optional
        Stop after this stage.
    skip : set of str
        Stages left out (reported as skipped).
    workers, dask_address, progress
        See :class:`placemine.registry.StageContext`.
    on_stage : callable, optional
        Called as ``on_stage(name, counts)`` after each stage (and for each skipped one), e.g.
        to print :func:`placemine.console.stage_line`.
    configs : dict, optional
        Stage name -> its config, an instance of the registry's config class of that stage
        (the class's defaults otherwise).
    isolate : bool
        Run each stage in a process of its own (``placemine index`` does), the store lending
        it the database file meanwhile: the memory a stage used goes with its process, so no
        stage starts with what earlier ones left (freed heap the C library keeps, DuckDB's
        caches, imported libraries' buffers). A 5,000-photo collection's match stage peaked
        at 1.04 GB in the coordinator after the earlier stages against 0.29 GB in a fresh
        process. Costs a process start and the stage's imports (about a second or two per
        stage). Ignored for an in-memory or read-only store.
    """

    gps_csv: str | None = None
    tags_csv: str | None = None
    until: str | None = None
    skip: frozenset[str] = frozenset()
    workers: int | None = None
    dask_address: str | None = None
    progress: bool = False
    on_stage: Callable[[str, dict], None] | None = None
    configs: dict[str, Any] = field(default_factory=dict)
    isolate: bool = False


def _plan(opts: PipelineOptions) -> list[tuple[StageSpec, Any]]:
    """The stages to run, in order, each with its config: every stage loads first (a stage
    that cannot load stops the run before anything is written)."""
    names = registry.stage_names()
    for name in [opts.until, *opts.skip, *opts.configs]:
        if name is not None and name not in names:
            raise KeyError(f"unknown stage {name!r}; stages: {', '.join(names)}")
    specs = registry.STAGES[: names.index(opts.until) + 1] if opts.until else list(registry.STAGES)
    plan = []
    for spec in specs:
        if spec.name in opts.skip:
            plan.append((spec, None))
            continue
        spec.load_all()
        plan.append((spec, _config(spec, opts)))
    return plan


def _config(spec: StageSpec, opts: PipelineOptions) -> Any:
    cls = spec.config_class()
    cfg = opts.configs.get(spec.name)
    if cfg is None:
        cfg = cls(gps_csv=opts.gps_csv, tags_csv=opts.tags_csv) if spec.name == "ingest" else cls()
    if not isinstance(cfg, cls):
        raise TypeError(f"the {spec.name} stage's config must be a {cls.__name__}, not {type(cfg).__name__}")
    return cfg


def _run_one(store: Store, spec: StageSpec, cfg: Any, ctx: StageContext, isolate: bool) -> dict:
    t0 = time.perf_counter()
    if isolate and str(store.path) != ":memory:" and not store.read_only:
        out = _run_isolated(store, spec, cfg, ctx)
    else:
        out = run_stage(store, spec, cfg, ctx)
        release_memory(store)
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


def run_pipeline(store: Store, photos: str | None, **options: Any) -> dict:
    """Run the registered stages (:data:`placemine.registry.STAGES`) in order on ``photos``
    (None: reuse what is ingested).

    Parameters
    ----------
    store : Store
    photos : str, optional
        The folder of photos.
    **options
        The fields of :class:`PipelineOptions` (``until``, ``skip``, ``workers``,
        ``configs``, ``isolate``, ...).

    Returns
    -------
    dict
        stage name -> that stage's summary (counts, seconds).

    Raises
    ------
    NoPhotosError
        The folder holds no photo and the database none either.
    placemine.registry.StageLoadError
        A stage to run cannot be loaded (before any stage runs).
    KeyError
        ``until``, ``skip`` or ``configs`` names no registered stage.
    """
    opts = PipelineOptions(**{**options, "skip": frozenset(options.get("skip") or ()),
                              "configs": dict(options.get("configs") or {})})
    ctx = StageContext(photos=photos, workers=opts.workers, dask_address=opts.dask_address,
                       progress=opts.progress)
    report: dict[str, Any] = {}
    # loading every stage imports cv2, faiss, pycolmap, scipy, ... (seconds; a minute on a
    # loaded machine) and touches no table: readers get the file meanwhile
    with store.released():
        plan = _plan(opts)
    for spec, cfg in plan:
        out = {"skipped": "--skip"} if cfg is None else _run_one(store, spec, cfg, ctx, opts.isolate)
        report[spec.name] = out
        if opts.on_stage:
            opts.on_stage(spec.name, out)
    if not store.read_only and str(store.path) != ":memory:":
        from index.query_cache import query_arrays

        # the query-time arrays beside the database, so that the first query maps them
        # rather than building them (a no-op when current or without a vocabulary)
        query_arrays(store)
    return report
