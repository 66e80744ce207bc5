"""The pipeline behind `placemine index`: every stage in order, each resumable.

A stage here is a thin call into its package's ``run_<stage>`` adapter; the adapters skip
work already stored, so rerunning the pipeline after a crash resumes where it stopped.
`placemine index` runs each stage in a process of its own (:func:`run_pipeline` with
``isolate``), so what one stage leaves in memory does not weigh on the next.
"""

from __future__ import annotations

import functools
import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from index.store import Store


@dataclass(frozen=True)
class Stage:
    """One pipeline stage: its name, the adapter ``module:function`` and what it needs."""

    name: str
    target: str
    help: str

    def load(self) -> Callable[..., Any] | None:
        mod_name, fn_name = self.target.split(":")
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name == mod_name:
                return None
            raise
        return getattr(mod, fn_name, None)


STAGES: list[Stage] = [
    Stage("ingest", "placemine.pipeline:_stage_ingest", "walk the folder, read EXIF"),
    Stage("extract", "placemine.stages:stage_extract", "SIFT features"),
    Stage("vocab", "placemine.stages:stage_vocab", "visual vocabulary (faiss k-means)"),
    Stage("retrieve", "placemine.stages:stage_retrieve", "TF-IDF retrieval, candidate pairs"),
    Stage("match", "placemine.stages:stage_match", "matching + RANSAC verification"),
    Stage("tracks", "placemine.stages:stage_tracks", "tracks (union-find)"),
    Stage("reconstruct", "placemine.stages:stage_reconstruct", "one model per component, geo-registered"),
    Stage("summarize", "placemine.stages:stage_summarize", "canonical views, ranked places, GPS clusters"),
    Stage("describe", "placemine.stages:stage_describe", "scene descriptors for geolocation"),
]
STAGE_NAMES = [s.name for s in STAGES]


class NoPhotosError(Exception):
    """`placemine index FOLDER` found no photo to work on."""


def _stage_ingest(store: Store, ctx: dict) -> dict:
    from index.ingest import IngestConfig, run_ingest

    if ctx.get("photos") is None:
        return {"skipped": "no folder given"}
    s = run_ingest(store, ctx["photos"], IngestConfig(gps_csv=ctx.get("gps_csv"), tags_csv=ctx.get("tags_csv")),
                   workers=ctx.get("workers"), dask_address=ctx.get("dask_address"),
                   progress=ctx.get("progress", False))
    d = s.as_dict()
    if d["found"] == 0 and store.count("images") == 0:
        # Stop here with the reason, not two stages later with "too few descriptors".
        raise NoPhotosError(f"no photos found in {ctx['photos']} (JPEG, PNG, TIFF or WebP files, "
                            "searched recursively)")
    out = {k: d[k] for k in ("found", "new_images", "duplicates", "errors", "unreadable_folders",
                             "images_per_s")}
    if d.get("gps_csv"):
        out["gps_csv"] = d["gps_csv"]
    if d.get("tags_csv"):
        out["tagged"] = d["tags_csv"]["applied"]
    return out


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


class StageProcessError(RuntimeError):
    """A stage's own process ended without a result (killed, out of memory)."""


def _stage_child(db_path: str, name: str, ctx: dict, conn) -> None:
    """Body of a stage's own process: open the database, run the stage, send back
    ``("ok", counts)`` or ``("error", exception)`` (with the stage's traceback as a note)."""
    import traceback

    try:
        fn = next(s for s in STAGES if s.name == name).load()
        with Store(db_path) as store:
            out = fn(store, ctx) or {}
        conn.send(("ok", out))
    except BaseException as e:  # noqa: BLE001 - every ending goes back to the caller, Ctrl-C too
        e.add_note(f"(in the process of the {name} stage)\n" + "".join(traceback.format_exception(e)))
        try:
            conn.send(("error", e))
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
            conn.send(("error", RuntimeError(f"{name}: {type(e).__name__}: {e}")))
    finally:
        conn.close()


def _run_isolated(store: Store, name: str, ctx: dict) -> dict:
    """Run stage ``name`` in a fresh process (spawned: a new interpreter, nothing inherited
    but the arguments) while ``store`` lends it the database file; ``store`` is connected
    again however the stage ends."""
    import multiprocessing

    mp = multiprocessing.get_context("spawn")
    recv, send = mp.Pipe(duplex=False)
    store.close()
    try:
        proc = mp.Process(target=_stage_child, args=(str(store.path), name, ctx, send), name=f"placemine-{name}")
        proc.start()
        send.close()  # the child's end only: EOF when it dies
        try:
            kind, value = recv.recv()
        except EOFError:
            proc.join()
            raise StageProcessError(f"the {name} stage's process ended without a result (exit code "
                                    f"{proc.exitcode}); rerun to resume") from None
        except KeyboardInterrupt:
            # Ctrl-C reached the child too: let it record its run as failed and stop its workers
            proc.join(timeout=60)
            if proc.is_alive():
                proc.terminate()
            raise
        finally:
            proc.join()
            recv.close()
    finally:
        store.reopen()
    if kind == "error":
        raise value
    return value


def run_pipeline(store: Store, photos: str | None, gps_csv: str | None = None,
                 tags_csv: str | None = None, until: str | None = None, skip: set[str] | None = None,
                 workers: int | None = None, dask_address: str | None = None,
                 progress: bool = False,
                 on_stage: Callable[[str, dict], None] | None = None,
                 configs: dict[str, Any] | None = None, isolate: bool = False) -> dict:
    """Run the stages in order on ``photos`` (None: reuse what is ingested).

    Parameters
    ----------
    on_stage : callable, optional
        Called as ``on_stage(name, counts)`` after each stage (and for each skipped one), e.g.
        to print :func:`placemine.console.stage_line`.
    configs : dict, optional
        Maps a stage name to its config (its package's defaults otherwise).
    isolate : bool
        Run each stage in a process of its own (``placemine index`` does), the store lending
        it the database file meanwhile: the memory a stage used goes with its process, so no
        stage starts with what earlier ones left (freed heap the C library keeps, DuckDB's
        caches, imported libraries' buffers). A 5,000-photo collection's match stage peaked
        at 1.04 GB in the coordinator after the earlier stages against 0.29 GB in a fresh
        process. Costs a process start and the stage's imports (about a second or two per
        stage). Ignored for an in-memory or read-only store.

    Returns
    -------
    dict
        stage name -> that stage's summary (counts, seconds).

    Raises
    ------
    NoPhotosError
        The folder holds no photo and the database none either.
    """
    ctx = dict(photos=photos, gps_csv=gps_csv, tags_csv=tags_csv, workers=workers, dask_address=dask_address,
               progress=progress, configs=dict(configs or {}))
    skip = skip or set()
    report: dict[str, Any] = {}
    for st in STAGES:
        if st.name in skip:
            report[st.name] = {"skipped": "--skip"}
            if on_stage:
                on_stage(st.name, report[st.name])
        else:
            fn = st.load()
            if fn is None:
                continue
            t0 = time.perf_counter()
            if isolate and str(store.path) != ":memory:" and not store.read_only:
                out = _run_isolated(store, st.name, ctx)
            else:
                out = fn(store, ctx) or {}
                release_memory(store)
            out["seconds"] = round(time.perf_counter() - t0, 2)
            report[st.name] = out
            if on_stage:
                on_stage(st.name, out)
        if until and st.name == until:
            break
    return report
