"""CLI options generated from the config dataclasses: one source for every setting."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import click
import pytest

from index.bow import BowConfig
from index.config import setting_meta
from index.features import ExtractConfig
from index.ingest import IngestConfig
from index.pairs import PairsConfig
from index.retrieval import RetrieveConfig
from index.vocab_settings import VocabConfig
from placemine.cli import cli
from placemine.commands.core import index_configs
from placemine.commands.index import pairs_config
from placemine.commands.options import config_options, make_config
from placemine.query import QueryConfig
from sfm.match import MatchConfig
from sfm.reconstruct import ReconstructConfig
from sfm.tracks import TrackConfig
from summarize.canonical import CanonicalConfig
from summarize.stage import SummarizeConfig
from summarize.tags import TagConfig


def parse(name: str, *args: str) -> dict:
    """The keyword arguments a command's function would receive for ``args``."""
    cli.load_all()
    cmd = cli.commands[name]
    ctx = cmd.make_context(name, list(args), resilient_parsing=False)
    return dict(ctx.params)


# command -> the configs built from its options alone (no prefix)
STAGE_CONFIGS = {"extract": ExtractConfig, "vocab": VocabConfig, "match": MatchConfig,
                 "tracks": TrackConfig, "reconstruct": ReconstructConfig, "ingest": IngestConfig}


@pytest.mark.parametrize("name", sorted(STAGE_CONFIGS))
def test_command_defaults_are_the_dataclass_defaults(name):
    cls = STAGE_CONFIGS[name]
    extra = ("path",) if name == "ingest" else ()
    opts = parse(name, *extra)
    assert make_config(cls, opts) == cls()


def test_every_setting_field_has_an_option_and_help():
    """Each field made with setting() is an option of its stage command, with help text."""
    cli.load_all()
    for name, cls in STAGE_CONFIGS.items():
        params = {p.name for p in cli.commands[name].params}
        for f in dataclasses.fields(cls):
            meta = setting_meta(f)
            if meta is None or not meta["cli"]:
                continue
            assert f.name in params, (name, f.name)
            assert meta["help"], (cls.__name__, f.name)


def test_retrieve_builds_the_three_configs():
    assert pairs_config(parse("retrieve")) == PairsConfig()
    cfg = pairs_config(parse("retrieve", "-k", "7", "--no-spatial", "--min-spatial-inliers", "9",
                             "--tf-mode", "log", "--chunk", "32", "--min-pairs-per-image", "50"))
    assert cfg.k == 7 and cfg.chunk_images == 32 and cfg.bow.chunk_images == 32
    assert cfg.retrieval == RetrieveConfig(spatial=False, min_spatial_inliers=9)
    assert cfg.bow == BowConfig(tf_mode="log", chunk_images=32)
    assert cfg.min_pairs_per_image == 7  # at most k, as before


def test_old_flags_keep_working():
    m = make_config(MatchConfig, parse("match", "--min-inliers", "20", "--no-nfa", "--max-error", "2",
                                       "--no-mutual", "--chunk", "8"))
    assert (m.min_two_view_inliers, m.max_nfa, m.max_error_px, m.mutual, m.chunk_pairs) == (20, None, 2.0,
                                                                                            False, 8)
    r = make_config(ReconstructConfig, parse("reconstruct", "--min-images", "4", "--min-inliers", "30",
                                             "--no-split", "--no-relax-init"))
    assert (r.min_component_images, r.min_edge_inliers, r.split_components, r.relax_init) == (4, 30, False, False)
    v = make_config(VocabConfig, parse("vocab", "--words", "512", "--iterations", "3", "--index", "flat"))
    assert (v.n_words, v.n_iter, v.index_kind) == (512, 3, "flat")
    q = make_config(QueryConfig, parse("query", "x.jpg", "-k", "5", "--verify", "3", "--min-inliers", "25",
                                       "--no-geolocate"))
    assert q == QueryConfig(k=5, verify_top=3, min_place_inliers=25, geolocate=False)


def test_ranges_and_choices_are_enforced():
    cli.load_all()
    for name, args in [("extract", ["--max-image-size", "8"]), ("match", ["--ratio", "1.5"]),
                       ("reconstruct", ["--mapper", "magic"]), ("vocab", ["--words", "1"])]:
        with pytest.raises(click.BadParameter):
            parse(name, *args)


def test_tuple_settings_parse_and_validate():
    from geoloc.knn import IndexConfig
    from geoloc.stages import DescribeConfig

    assert make_config(DescribeConfig, parse("describe", "--kinds", "gist, lab")).kinds == ("gist", "lab")
    assert make_config(DescribeConfig, parse("describe")) == DescribeConfig()
    with pytest.raises(click.BadParameter):
        parse("describe", "--kinds", "gist,nope")
    opts = parse("geolocate", "p.jpg", "--kinds", "gist,tiny", "--weights", "2,1")
    assert make_config(IndexConfig, opts) == IndexConfig(kinds=("gist", "tiny"), weights=(2.0, 1.0))
    with pytest.raises(click.UsageError):  # one weight per kind
        make_config(IndexConfig, parse("geolocate", "p.jpg", "--kinds", "gist,tiny", "--weights", "2"))


def test_index_forwards_the_stage_options_users_change():
    assert index_configs(parse("index")) == {"extract": ExtractConfig(), "vocab": VocabConfig(),
                                             "retrieve": PairsConfig(), "reconstruct": ReconstructConfig(),
                                             "summarize": SummarizeConfig()}
    c = index_configs(parse("index", "--max-image-size", "800", "--max-features", "2000", "--words", "1024",
                            "-k", "9", "--mapper", "global", "--camera-sharing", "single", "--rank-by", "photos",
                            "--max-views", "7", "--top-tags", "2"))
    assert c["summarize"] == SummarizeConfig(rank_by="photos", canonical=CanonicalConfig(max_views=7),
                                             tags=TagConfig(top_k=2))
    assert c["extract"] == ExtractConfig(max_image_size=800, max_features=2000)
    assert c["vocab"] == VocabConfig(n_words=1024)
    assert c["retrieve"] == PairsConfig(k=9)
    assert c["reconstruct"] == ReconstructConfig(mapper="global", camera_sharing="single")


def test_index_help_lists_stages_and_forwarded_options():
    r = subprocess.run([sys.executable, "-m", "placemine", "index", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for flag in ("--max-image-size", "--max-features", "--words", "-k", "--mapper", "--camera-sharing",
                 "--rank-by", "--max-views", "--top-tags", "--workers"):
        assert flag in text
    assert "ingest, extract, vanishing-points, vocab, retrieve, match, tracks, reconstruct, related, summarize, orbits, describe" in text


def test_index_runs_with_forwarded_settings(tmp_path, synth_small):
    db = tmp_path / "pm.duckdb"
    r = subprocess.run([sys.executable, "-m", "placemine", "index", str(synth_small), "--db", str(db),
                        "--until", "extract", "--max-image-size", "200", "--max-features", "300",
                        "--workers", "1", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    from index.store import Store

    with Store(db, read_only=True) as s:
        cfg = json.loads(s.con.execute("SELECT config_json FROM runs WHERE stage = 'extract'").fetchall()[0][0])
        n_max = s.con.execute("SELECT max(n_features) FROM features").fetchall()[0][0]
    assert cfg["max_image_size"] == 200 and cfg["max_features"] == 300
    assert 0 < n_max <= 300


def test_command_scan_matches_the_modules():
    """`placemine --help` lists commands read from the source without importing them; it must be true."""
    from placemine.commands import (
        COMMAND_MODULES,
        command_module,
        command_modules,
        load_commands,
        scan_commands,
    )

    g = click.Group()
    load_commands(g, COMMAND_MODULES)
    scanned = scan_commands()
    assert set(g.commands) == set(scanned) and len(scanned) >= 15
    # the quick lookup of a command's module (running one command) finds the same
    assert command_modules() == {name: module for name, (module, _) in scanned.items()}
    assert all(command_module(name) == module for name, (module, _) in scanned.items())
    for name, cmd in g.commands.items():
        assert cmd.get_short_help_str(200) == click.utils.make_default_short_help(scanned[name][1], 200), name


def test_help_does_not_import_the_stage_packages():
    code = ("import sys; from placemine.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('cv2', 'faiss', 'pycolmap', 'duckdb') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_config_options_only_and_prefix():
    @click.command()
    @config_options(ExtractConfig, only=("max_features",), prefix="x__")
    def f(**kw):
        return kw

    ctx = f.make_context("f", ["--max-features", "5"])
    assert ctx.params == {"x__max_features": 5}
    assert make_config(ExtractConfig, dict(ctx.params), prefix="x__") == ExtractConfig(max_features=5)


def test_synth_options_are_the_dataclass():
    from placemine.synth import SynthConfig

    opts = parse("synth", "out")
    assert opts.pop("size") == "640x480"
    assert make_config(SynthConfig, opts, width=640, height=480) == SynthConfig()
    opts = parse("synth", "out", "--jpeg-quality", "70-90", "--places", "3", "--viewpoints", "2")
    opts.pop("size")
    assert make_config(SynthConfig, opts) == SynthConfig(jpeg_quality=(70, 90), places=3, viewpoints=2)
    with pytest.raises(click.BadParameter):
        parse("synth", "out", "--jpeg-quality", "high")


def test_summarize_options_are_the_dataclasses():
    from placemine.commands.summarize import summarize_config

    assert summarize_config(parse("summarize")) == SummarizeConfig()
    cli.load_all()
    params = {p.name for p in cli.commands["summarize"].params}
    for cls, prefix in ((SummarizeConfig, ""), (CanonicalConfig, "canonical__"), (TagConfig, "tags__")):
        for f in dataclasses.fields(cls):
            meta = setting_meta(f)
            if meta is not None and meta["cli"]:
                assert prefix + f.name in params and meta["help"], (cls.__name__, f.name)
    cfg = summarize_config(parse("summarize", "--alpha", "1.5", "--beta", "4", "--max-views", "9", "--landmark-km",
                                 "0.2", "--city-km", "20", "--rank-by", "days", "--top-tags", "3", "--chunk", "100",
                                 "--tag-min-photos", "4", "--tag-max-p", "0.05"))
    assert cfg == SummarizeConfig(canonical=CanonicalConfig(alpha=1.5, beta=4.0, max_views=9),
                                  tags=TagConfig(top_k=3, min_photos=4, max_p_value=0.05), landmark_km=0.2,
                                  city_km=20.0, rank_by="days", chunk_photos=100)
    for args in (["--rank-by", "likes"], ["--landmark-km", "0"], ["--max-views", "0"], ["--tag-max-p", "2"]):
        with pytest.raises(click.BadParameter):
            parse("summarize", *args)
