"""`placemine match`, `tracks`, `reconstruct`: structure from motion (`export` is in explore.py)."""

from __future__ import annotations

import click

from placemine.commands.common import (
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)


def _need(store, table: str, db_path: str, hint: str) -> None:
    if not store.has_table(table) or store.count(table) == 0:
        raise click.ClickException(f"no {table.replace('_', ' ')} in {db_path} (run `placemine {hint}` first)")


def register(cli: click.Group) -> None:
    @cli.command("match")
    @db_option
    @click.option("--ratio", type=click.FloatRange(0, 1, min_open=True), default=0.8, show_default=True,
                  help="Lowe's ratio test (Photo Tourism used 0.6).")
    @click.option("--min-inliers", type=click.IntRange(min=5), default=15, show_default=True,
                  help="RANSAC inliers a verified pair needs.")
    @click.option("--max-nfa", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
                  help="A verified pair's inliers must be this unlikely by chance too: a-contrario "
                       "number of false alarms below this.")
    @click.option("--no-nfa", is_flag=True, help="Verify on the inlier count alone (COLMAP's rule).")
    @click.option("--max-error", "max_error_px", type=click.FloatRange(min=0, min_open=True), default=4.0,
                  show_default=True, help="RANSAC threshold in pixels.")
    @click.option("--no-mutual", is_flag=True, help="Skip the mutual nearest-neighbour check.")
    @click.option("--chunk", "chunk_pairs", type=click.IntRange(min=1), default=256, show_default=True,
                  help="Pairs per committed chunk.")
    @click.option("--redo", is_flag=True, help="Forget stored matches first.")
    @click.option("--nn", type=click.Choice(["ivf", "exact"]), default="ivf", show_default=True,
                  help="Descriptor search: a faiss inverted file per photo (the mutual check stays "
                       "exact) or brute force.")
    @workers_option
    @dask_option
    @json_option
    def match(db_path, ratio, min_inliers, max_nfa, no_nfa, max_error_px, no_mutual, chunk_pairs, redo, nn, workers,
              dask_address, as_json):
        """Match and verify (RANSAC F/E/H) every candidate pair not done yet (resumable)."""
        from sfm.match import MatchConfig, run_match

        with open_db(db_path, must_exist=True) as store:
            _need(store, "candidate_pairs", db_path, "retrieve")
            cfg = MatchConfig(ratio=ratio, mutual=not no_mutual, min_inliers=min_inliers,
                              max_nfa=None if no_nfa else max_nfa, max_error_px=max_error_px,
                              chunk_pairs=chunk_pairs, nn=nn)
            counts = run_match(store, cfg, workers=workers, dask_address=dask_address,
                               progress=is_tty() and not as_json, redo=redo)
        emit(counts, as_json, key_value_lines)

    @cli.command("tracks")
    @db_option
    @click.option("--min-length", type=click.IntRange(min=2), default=2, show_default=True,
                  help="Drop tracks seen in fewer photos.")
    @json_option
    def tracks(db_path, min_length, as_json):
        """Build feature tracks from the verified matches (inconsistent tracks dropped)."""
        from sfm.tracks import TrackConfig, run_tracks, track_length_histogram

        with open_db(db_path, must_exist=True) as store:
            _need(store, "matches", db_path, "match")
            counts = run_tracks(store, TrackConfig(min_length=min_length))
            counts["track_length_histogram"] = track_length_histogram(store)
        emit(counts, as_json, key_value_lines)

    @cli.command("reconstruct")
    @db_option
    @click.option("--mapper", type=click.Choice(["incremental", "global"]), default="incremental",
                  show_default=True, help="pycolmap incremental (COLMAP) or global (GLOMAP) mapping.")
    @click.option("--min-images", "min_component_images", type=click.IntRange(min=2), default=3,
                  show_default=True, help="Smallest component reconstructed as a place.")
    @click.option("--min-inliers", "min_edge_inliers", type=click.IntRange(min=5), default=15,
                  show_default=True, help="Track-consistent inliers an image-graph edge needs.")
    @click.option("--camera-sharing", type=click.Choice(["auto", "per-image", "single"]), default="auto",
                  show_default=True,
                  help="Share intrinsics between photos with identical EXIF camera and focal (auto), "
                       "never (per-image), or between all photos of one size (single).")
    @click.option("--no-relax-init", is_flag=True,
                  help="Don't map a component again with relaxed checks when photos are left out or "
                       "split over several models (forward motion allowed; 8 degree initial and "
                       "0.75 degree point triangulation angles).")
    @click.option("--no-split", is_flag=True,
                  help="Map each connected component whole, instead of as the parts that no photo "
                       "can be registered across (fewer inliers into the other part than the "
                       "mapper's absolute-pose minimum).")
    @click.option("--seed", type=int, default=0, show_default=True)
    @click.option("--redo", is_flag=True, help="Rebuild every component's reconstruction.")
    @workers_option
    @dask_option
    @json_option
    def reconstruct(db_path, mapper, min_component_images, min_edge_inliers, camera_sharing, no_relax_init,
                    no_split, seed, redo, workers, dask_address, as_json):
        """Reconstruct every place (component of >= 3 photos), bundle-adjust, geo-register."""
        from sfm.reconstruct import ReconstructConfig, run_reconstruct

        with open_db(db_path, must_exist=True) as store:
            _need(store, "matches", db_path, "match")
            if not store.has_table("tracks") or (store.count("tracks") == 0 and
                                                 store.con.execute("SELECT count(*) FROM matches WHERE verified"
                                                                   ).fetchall()[0][0] > 0):
                raise click.ClickException(f"no tracks in {db_path} (run `placemine tracks` first)")
            cfg = ReconstructConfig(mapper=mapper, min_component_images=min_component_images,
                                    min_edge_inliers=min_edge_inliers, camera_sharing=camera_sharing,
                                    relax_init=not no_relax_init, split_components=not no_split,
                                    seed=seed)
            counts = run_reconstruct(store, cfg, workers=workers, dask_address=dask_address,
                                     progress=is_tty() and not as_json, redo=redo)
        emit(counts, as_json, key_value_lines)
