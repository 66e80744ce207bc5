"""placemine.registry: each stage described once, read by the pipeline, the commands and stats."""

from __future__ import annotations

import dataclasses
import sys

import click
import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from index.config import setting, setting_meta
from index.pairs import PairsConfig
from index.stage import Chunks
from index.store import Store
from index.vocab_settings import VocabConfig
from placemine import registry
from placemine.commands.options import stage_config
from placemine.pipeline import run_pipeline
from placemine.registry import STAGES, StageLoadError, StageSpec

INDEX_STAGES = ["ingest", "extract", "vanishing-points", "vocab", "retrieve", "match", "tracks", "reconstruct", "related", "summarize", "orbits", "describe"]
# tables every run touches, owned by the store itself
BOOKKEEPING = {"runs", "placemine_meta", "schema_versions"}


def _parse(cli: click.Group, name: str, *args: str) -> dict:
    cmd = cli.get_command(click.Context(cli), name)
    return dict(cmd.make_context(name, list(args)).params)


def _setting_params(spec: StageSpec) -> set[str]:
    """The parameter names the registry says the stage's command has: one per setting."""
    want = set()
    for prefix, cls, part in [("", spec.config_class(), None)] + [
            (f"{p.field}__", c, p) for p, c in zip(spec.parts, spec.part_classes().values(), strict=True)]:
        for f in dataclasses.fields(cls):
            meta = setting_meta(f)
            if meta is None or not meta["cli"] or (part and (f.name in part.exclude or
                                                              (part.only is not None and f.name not in part.only))):
                continue
            want.add(prefix + f.name)
    return want


def test_every_index_stage_is_one_entry_that_loads():
    assert [s.name for s in STAGES] == INDEX_STAGES
    for spec in STAGES:
        spec.load_all()  # config, parts, adapter, builder: all importable
        assert dataclasses.is_dataclass(spec.config_class()) and spec.config_class().__dataclass_params__.frozen
        assert spec.writes, spec.name


@pytest.mark.parametrize("spec", STAGES, ids=lambda s: s.name)
def test_config_class_generates_the_command_options(spec):
    """Each stage's command has one option per setting of its config (and parts), and its
    defaults build the config's defaults."""
    from placemine.cli import cli

    cmd = cli.get_command(click.Context(cli), spec.cli_name)
    params = {p.name for p in cmd.params}
    want = _setting_params(spec)
    assert want and want <= params, sorted(want - params)
    extra = ("photos",) if spec.name == "ingest" else ()
    assert stage_config(spec, _parse(cli, spec.cli_name, *extra)) == spec.config_class()()


def test_declared_tables_exist_in_their_owners_schemas(tmp_path):
    from geoloc.stages import ensure_geoloc_schema
    from sfm import schema as sfm_schema
    from summarize import schema as summarize_schema

    with Store(tmp_path / "s.duckdb") as store:  # the index schema: created by the store
        sfm_schema.ensure(store)
        ensure_geoloc_schema(store)
        summarize_schema.ensure(store)
        tables = set(store.tables())
    written: set[str] = set()
    for spec in STAGES:
        assert set(spec.writes) <= tables, (spec.name, set(spec.writes) - tables)
        # what a stage needs is written by a stage before it
        assert set(spec.needs) <= written, (spec.name, set(spec.needs) - written)
        written |= set(spec.writes)


def test_each_stage_writes_the_tables_it_declares(synth_small, tmp_path, monkeypatch):
    """Run the pipeline; after each stage the tables whose rows changed are among its
    ``writes``, it wrote rows into at least one of them, and the runner mapped its declared
    per-item ``task`` (nothing for a stage without one)."""
    import index.stage

    monkeypatch.setattr("index.search.SMALL_COLLECTION_PHOTOS", 0)  # vocab and retrieval run
    changed: dict[str, set[str]] = {}
    tasks: list[str] = []
    ran: dict[str, set[str]] = {}
    real_drive = index.stage._drive

    def drive(buf, ex, task):
        tasks.append(f"{task.__module__}:{task.__name__}")
        return real_drive(buf, ex, task)

    monkeypatch.setattr(index.stage, "_drive", drive)
    with Store(tmp_path / "pm.duckdb") as store:
        before = {t: store.count(t) for t in store.tables()}

        def on_stage(name: str, counts: dict) -> None:
            nonlocal before
            now = {t: store.count(t) for t in store.tables()}
            changed[name] = {t for t, n in now.items() if n != before.get(t, 0)} - BOOKKEEPING
            before = now
            ran[name] = set(tasks)
            tasks.clear()

        run_pipeline(store, str(synth_small / "images"), workers=1, on_stage=on_stage,
                     configs={"vocab": VocabConfig(n_words=256), "retrieve": PairsConfig(k=8)})
    assert list(changed) == INDEX_STAGES
    for spec in STAGES:
        assert changed[spec.name] <= set(spec.writes), (spec.name, changed[spec.name] - set(spec.writes))
        assert changed[spec.name], spec.name
        assert ran[spec.name] == ({spec.task} if spec.task else set()), spec.name


def _broken_spec(config: str) -> StageSpec:
    return StageSpec("broken", "a stage that does not load", config=config, run="placemine.stages:stage_tracks")


@pytest.mark.parametrize("config", ["placemine.no_such_stage:Config", "placemine.stages:NoSuchConfig",
                                    "broken_stage_module:Config"])
def test_a_stage_that_cannot_load_is_an_error_before_anything_runs(config, tmp_path, monkeypatch):
    (tmp_path / "broken_stage_module.py").write_text("import no_such_dependency_of_placemine\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, "STAGES", [*STAGES, _broken_spec(config)])
    photos = tmp_path / "photos"
    photos.mkdir()
    with Store(tmp_path / "pm.duckdb") as store:
        with pytest.raises(StageLoadError, match="stage broken: cannot load"):
            run_pipeline(store, str(photos), workers=1)
        assert store.count("runs") == 0  # no stage ran
    # `placemine index`: one line, non-zero exit, nothing written
    from placemine.cli import cli

    r = CliRunner().invoke(cli, ["index", str(photos), "--db", str(tmp_path / "cli.duckdb"), "--workers", "1"])
    assert r.exit_code == 1 and "stage broken: cannot load" in r.output, (r.output, r.exception)
    sys.modules.pop("broken_stage_module", None)


# --- adding a stage is one entry ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BrightnessConfig:
    """A test stage's settings: a pixel scale and the chunk."""

    scale: float = setting(2.0, "Multiplies each photo's mean pixel.", min=0)
    chunk_images: int = setting(3, "Photos per committed chunk.", min=1, flags=("--chunk",))


def _brightness(item: tuple[int, str, float]) -> float:
    import cv2

    image_id, path, scale = item
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("unreadable")
    return scale * float(img.mean())


def brightness_chunks(store: Store, cfg: BrightnessConfig, run) -> Chunks:
    """The todo (photos not done), the task and the writer of the test stage."""
    store.con.execute("CREATE TABLE IF NOT EXISTS brightness (image_id INTEGER PRIMARY KEY, value DOUBLE)")
    from index.images import read_image_files

    done = {i for (i,) in store.con.execute("SELECT image_id FROM brightness").fetchall()}
    todo = [(i, p) for i, p in sorted(read_image_files(store).items()) if i not in done]

    def write(ok: list, failed: list) -> dict:
        store.insert_arrow("brightness", pa.table({
            "image_id": pa.array([item[0] for item, _ in ok], pa.int32()),
            "value": pa.array([v for _, v in ok], pa.float64())}))
        if failed:
            raise ValueError(failed[0][1].message)
        return {"photos": len(ok)}

    return Chunks([(i, p, cfg.scale) for i, p in todo], _brightness, write, chunk=cfg.chunk_images,
                  total=len(todo), unit="img")


@pytest.fixture
def with_test_stage(monkeypatch):
    spec = StageSpec("brightness", "mean brightness of every photo", config=f"{__name__}:BrightnessConfig",
                     needs=("images",), writes=("brightness",), chunks=f"{__name__}:brightness_chunks")
    monkeypatch.setattr(registry, "STAGES", [*STAGES, spec])
    return spec


def test_one_entry_adds_a_stage_to_index_commands_and_stats(with_test_stage, synth_small, tmp_path):
    from placemine.cli import cli
    from placemine.commands import LazyGroup, scan_commands
    from placemine.stats import collect_stats, format_stats

    photos = str(synth_small / "images")
    db = tmp_path / "pm.duckdb"
    skip = set(INDEX_STAGES[1:])
    # the pipeline runs it after the others, with its config's defaults, in chunks
    with Store(db) as store:
        report = run_pipeline(store, photos, workers=1, skip=skip)
        n = store.count("images")
        assert report["brightness"]["photos"] == n > 0
        assert store.count("brightness") == n
        rec = store.con.execute("SELECT status, config_json FROM runs WHERE stage = 'brightness'").fetchall()
        assert rec[0][0] == "ok" and '"scale": 2.0' in rec[0][1]
        # stats lists it with its table and its run
        st = collect_stats(store)
        assert st["stages"]["brightness"]["tables"] == {"brightness": n}
        assert st["stages"]["brightness"]["last_run"]["status"] == "ok"
        assert "brightness" in format_stats(st)
    # a command of its own, its options generated from its config, listed by --help
    group = LazyGroup(name="placemine", modules=["stages"])
    assert scan_commands(["stages"])["brightness"][1].startswith("Mean brightness")
    cmd = group.get_command(click.Context(group), "brightness")
    assert {"scale", "chunk_images", "workers", "dask_address", "as_json"} <= {p.name for p in cmd.params}
    with Store(db) as store:
        store.con.execute("DELETE FROM brightness WHERE image_id IN (SELECT image_id FROM brightness LIMIT 4)")
    r = CliRunner().invoke(group, ["brightness", "--db", str(db), "--scale", "0.5", "--workers", "1", "--json"])
    assert r.exit_code == 0, r.output
    assert '"photos": 4' in r.output  # resumed: only the photos not done
    with Store(db, read_only=True) as store:
        vals = np.array([v for (v,) in store.con.execute("SELECT value FROM brightness").fetchall()])
    assert len(vals) == n and vals.min() > 0
    # `placemine index` knows its name (--until, --skip)
    r = CliRunner().invoke(cli, ["index", "--db", str(db), "--skip", "brightness", "--until", "ingest", "--json"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["index", "--db", str(db), "--until", "nope"])
    assert r.exit_code != 0 and "brightness" in r.output


def test_a_generated_command_names_the_stage_that_writes_what_it_needs(with_test_stage, tmp_path):
    from placemine.commands import LazyGroup

    db = tmp_path / "empty.duckdb"
    Store(db).close()
    group = LazyGroup(name="placemine", modules=["stages"])
    r = CliRunner().invoke(group, ["brightness", "--db", str(db)])
    assert r.exit_code != 0 and "no images in" in r.output and "placemine ingest" in r.output


def test_a_stage_command_can_have_another_name(monkeypatch):
    from placemine.commands import LazyGroup, command_modules, scan_commands

    spec = StageSpec("brightness", "mean brightness of every photo", config=f"{__name__}:BrightnessConfig",
                     needs=("images",), writes=("brightness",), chunks=f"{__name__}:brightness_chunks",
                     command_name="mean-brightness")
    monkeypatch.setattr(registry, "STAGES", [*STAGES, spec])
    group = LazyGroup(name="placemine", modules=["stages"])
    assert "mean-brightness" in scan_commands(["stages"]) and "brightness" not in scan_commands(["stages"])
    mods = command_modules(["stages"])
    assert mods["mean-brightness"] == "stages" and "brightness" not in mods
    assert group.get_command(click.Context(group), "mean-brightness").name == "mean-brightness"
