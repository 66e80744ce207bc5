"""`placemine describe`, `placemine geolocate PHOTO`, `placemine geoloc-eval` (the geoloc package)."""

from __future__ import annotations

import json
import os

import click

from geoloc.knn import IndexConfig
from geoloc.locate import LocateConfig
from geoloc.stages import EvalConfig
from placemine.commands.common import (
    OutputPath,
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    open_db,
    workers_option,
)
from placemine.commands.options import config_options, make_config, stage_config, stage_options
from placemine.registry import get_stage
from placemine.wiring import geoloc_inputs

_INDEX_OPTIONS = ("kinds", "weights")
_LOCATE_OPTIONS = ("estimator", "k", "bandwidth_km", "weighting", "tau", "coarse_km")


def _geoloc_options(f):
    f = click.option("--method", type=click.Choice(["auto", "knn", "1nn"]), default="auto", show_default=True,
                     help="auto: a verified instance match first (collection photos the SIFT index "
                          "verifies), else the 1-NN when it stands out, else the kNN mode; knn / 1nn: "
                          "that scene estimate alone.")(f)
    f = config_options(LocateConfig, only=_LOCATE_OPTIONS)(f)
    return config_options(IndexConfig, only=_INDEX_OPTIONS)(f)


def _geoloc_config(opts: dict):
    from geoloc.stages import GeolocConfig

    method = opts.pop("method", "auto")
    return GeolocConfig(index=make_config(IndexConfig, opts), locate=make_config(LocateConfig, opts),
                        method=method)


def _calibration_line(r: dict) -> str:
    if r.get("calibration") == "stored":
        return (f"\nuncertainty calibration: {r['calibration_photos']} photos located from the others, "
                f"stored ({r['calibration_seconds']} s)")
    if r.get("calibration") == "current":
        return "\nuncertainty calibration: the stored one is current"
    return "\nuncertainty calibration: none (no described photo with a position)"


def _km(x: float) -> str:
    from placemine.wording import distance

    return distance(x)


def register(cli: click.Group) -> None:
    cli.add_command(describe_cmd)
    cli.add_command(geolocate_cmd)
    cli.add_command(geoloc_eval_cmd)


@click.command("describe")
@db_option
@stage_options(get_stage("describe"))
@workers_option
@dask_option
@json_option
def describe_cmd(db_path, workers, dask_address, as_json, **opts):
    """Compute scene descriptors (Gist, tiny image, Lab histogram, ...) of every photo.

    Resumable: photos already described are skipped.
    """
    from geoloc.stages import run_describe, store_calibration

    cfg = stage_config(get_stage("describe"), opts)
    with open_db(db_path, must_exist=True) as store:
        try:
            res = run_describe(store, cfg, workers=workers, dask_address=dask_address,
                               progress=is_tty() and not as_json)
        except ValueError as e:
            raise click.ClickException(str(e)) from None
        res.update(store_calibration(store, run_id=res["run_id"], **geoloc_inputs(store)))
    from placemine.wording import count

    emit(res, as_json, lambda r: (
        f"described {count(r['described'], 'photo')} ({count(r['vectors'], 'descriptor')}, "
        f"{r['images_per_s']} img/s), {r['skipped']} already done, {count(r['errors'], 'error')}"
        + "".join(f"\n  {s}" for s in r["error_samples"])
        + _calibration_line(r)))


@click.command("geolocate")
@click.argument("photo", type=click.Path(dir_okay=False))
@db_option
@_geoloc_options
@click.option("--map-png", type=OutputPath("file"), default=None,
              help="Write the probability map over the globe as a PNG.")
@click.option("--geojson", type=OutputPath("file"), default=None,
              help="Write the estimate, neighbours and probable cells as GeoJSON.")
@click.option("--include-self", is_flag=True,
              help="Keep database photos identical to PHOTO (default: leave them out).")
@json_option
def geolocate_cmd(photo, db_path, map_png, geojson, include_self, as_json, **opts):
    """Estimate where PHOTO was taken, with the radius it lies within with probability 0.5.

    The answer is hierarchical (--method auto): collection photos that the SIFT index
    verifies against PHOTO, else its nearest scene when that stands out, else the mode of
    its nearest scenes (im2gps). The radius (uncertainty_km) is calibrated on the
    database's own photos, each located from the others.
    """
    from geoloc.stages import geolocate_photo
    from index.store import StoreError

    if not os.path.isfile(photo):
        raise click.ClickException(f"no such photo: {photo}")
    cfg = _geoloc_config(opts)
    store = open_db(db_path, read_only=True)
    try:
        res = geolocate_photo(store, photo, cfg, **geoloc_inputs(store),
                              exclude_same_file=not include_self, with_map=bool(map_png or geojson))
    except StoreError as e:
        raise click.ClickException(str(e)) from None
    finally:
        store.close()
    prob = res.pop("prob_map", None)
    if map_png:
        from geoloc.geo import MapMarks
        from geoloc.geo import map_png as write_png
        from placemine.explore.html import coastlines_lonlat

        marks = MapMarks(estimate=(res["lat_deg"], res["lon_deg"]),
                         estimate_label=f"estimate {res['lat_deg']:.3f}, {res['lon_deg']:.3f} "
                                        f"(within {_km(res['uncertainty_km'])}, p = 0.5)",
                         title=f"where {os.path.basename(photo)} was taken")
        write_png(prob, map_png, marks, coastlines=coastlines_lonlat())
    if geojson:
        from geoloc.geo import map_geojson

        gj = map_geojson(prob, {k_: res[k_] for k_ in ("lat_deg", "lon_deg", "method", "confidence")},
                         [{"lat_deg": n["lat_deg"], "lon_deg": n["lon_deg"], "image_id": n["image_id"],
                           "in_mode": n["in_mode"]} for n in res["neighbours"]])
        with open(geojson, "w") as fh:
            json.dump(gj, fh)
    from geoloc.search import method_label
    from placemine.wording import count

    emit(res, as_json, lambda r: (
        f"{r['lat_deg']:.5f}, {r['lon_deg']:.5f}  within {_km(r['uncertainty_km'])} with probability 0.5 "
        f"({method_label(r['method'], cfg)}; radius calibrated on "
        f"{count(r['calibration']['photos'], 'database photo')} "
        f"at {count(r['calibration']['places'], 'place')})\n"
        f"kNN estimate: {r['knn']['lat_deg']:.5f}, {r['knn']['lon_deg']:.5f}  (confidence {r['confidence']:.2f}, "
        f"{r['neighbours_in_mode']}/{r['neighbours_used']} neighbours near it)\n"
        f"1-NN: {r['nn1']['lat_deg']:.5f}, {r['nn1']['lon_deg']:.5f}  ({r['nn1']['path']})"))


@click.command("geoloc-eval")
@db_option
@config_options(EvalConfig)
@click.option("--queries", "queries_file", type=click.Path(dir_okay=False), default=None,
              help="Text file with one images.path per line to hold out instead.")
@_geoloc_options
@json_option
def geoloc_eval_cmd(db_path, queries_file, as_json, **opts):
    """Hold out geotagged photos; score the answer, 1-NN, kNN and chance at 1/25/200/750/2500 km.

    Also the share of queries within their uncertainty_km (0.5 when it is calibrated).
    """
    from geoloc.stages import EvalConfig, run_geoloc_eval
    from index.store import StoreError

    query_paths = None
    if queries_file is not None:
        try:
            with open(queries_file) as fh:
                query_paths = [ln.strip() for ln in fh if ln.strip() and not ln.startswith("#")]
        except OSError as e:
            raise click.ClickException(f"cannot read {queries_file}: {e.strerror}") from None
        if not query_paths:
            raise click.ClickException(f"{queries_file} lists no photo")
    elif opts["holdout_fraction"] >= 1:
        raise click.BadParameter("must be between 0 and 1 (exclusive)", param_hint="--holdout-fraction")
    geo = _geoloc_config(opts)
    cfg = make_config(EvalConfig, opts, geoloc=geo)
    store = open_db(db_path, must_exist=True)
    try:
        res = run_geoloc_eval(store, cfg, query_paths, **geoloc_inputs(store))
    except (StoreError, ValueError) as e:
        raise click.ClickException(str(e)) from None
    finally:
        store.close()
    if res["unmatched_queries"]:
        u = res["unmatched_queries"]
        click.echo(f"placemine: warning: {len(u)} listed photo(s) are not described photos with GPS "
                   f"(e.g. {u[0]})", err=True)
    if res["n"] == 0:
        raise click.ClickException("no query photo to evaluate")
    for w in res["warnings"]:
        click.echo(f"placemine: warning: {w}", err=True)
    if as_json:
        emit({k_: res[k_] for k_ in ("n", "median_km", "within_km", "within_uncertainty",
                                     "median_uncertainty_km", "method", "methods_used", "calibration",
                                     "database_size", "database_places", "warnings")}, True)
    else:
        click.echo(_eval_table(res))


def _eval_table(res: dict) -> str:
    th = list(res["within_km"]["knn"])
    used = ", ".join(f"{n} {m}" for m, n in res["methods_used"].items() if n)
    lines = [f"{res['n']} queries against {res['database_size']} photos ({res['database_places']} places)",
             f"{'':8}" + "".join(f"{t + ' km':>10}" for t in th) + f"{'median':>12}"]
    for m in ("auto", "knn", "1nn", "prior", "chance"):
        lines.append(f"{m:8}" + "".join(f"{res['within_km'][m][t]:9.1f}%" for t in th)
                     + (f"{res['median_km'][m]:10.0f} km" if res["median_km"][m] >= 100
                        else f"{res['median_km'][m]:10.2f} km"))
    lines.append("prior = every query answered with the database's densest point (what its geography "
                 "alone gets right)")
    lines.append(f"auto = --method {res['method']} ({used}); within their uncertainty_km: "
                 f"{100 * res['within_uncertainty']:.1f}% (calibrated: 50%; median radius "
                 f"{_km(res['median_uncertainty_km'])})")
    return "\n".join(lines)
