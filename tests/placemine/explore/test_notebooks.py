"""The notebooks run, top to bottom, with nbclient (as CI does), and are stored without outputs."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

NOTEBOOKS = Path(__file__).resolve().parents[3] / "notebooks"
NAMES = ["01_collection", "02_reconstruction", "03_geolocation", "04_summaries"]


def _execute(name: str, env: dict[str, str | None]) -> tuple[object, float]:
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    old = {k: os.environ.get(k) for k in env}
    for k, v in env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    try:
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
        return nb, time.perf_counter() - t0
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _outputs(nb) -> list[dict]:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]


def test_notebooks_are_stored_without_outputs():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == NAMES
    for name in NAMES:
        nb = json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())
        for c in nb["cells"]:
            if c["cell_type"] == "code":
                assert c["outputs"] == [] and c["execution_count"] is None, name


def test_notebooks_define_nothing(explore_db):
    """What a notebook needs lives in the library: no def or class in a notebook cell."""
    for name in NAMES:
        nb = json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())
        for c in nb["cells"]:
            src = "".join(c["source"])
            if c["cell_type"] == "code":
                assert "def " not in src and "class " not in src and "lambda" not in src, name


def _outputs_page(nb) -> str:
    """The notebook's outputs as one HTML page, in order, as Jupyter puts them in its page
    (HTML outputs as they are, their scripts run; text escaped)."""
    import html

    parts = []
    for o in _outputs(nb):
        if o.output_type == "stream":
            parts.append(f"<pre>{html.escape(o.text)}</pre>")
        elif "text/html" in o.get("data", {}):
            parts.append(f"<div class=\"output\">{o.data['text/html']}</div>")
    return ("<!doctype html><html><head><meta charset=\"utf-8\"></head><body>" + "\n".join(parts)
            + "<script>window.outputsReady = true;</script></body></html>")


def _check_figures_offline(name: str, nb, tmp_path, artefacts) -> dict:
    """Every figure of the notebook drawn in headless Chromium with the network off: no
    request, no console error, maps with their land and coastlines (they were blank offline:
    plotly.js fetched the topojson from its CDN, and MathJax came from another)."""
    from placemine.explore.browser import Chromium, find_chromium

    if find_chromium() is None:
        pytest.skip("no chromium binary (apt-get install chromium)")
    pytest.importorskip("websocket")
    page_file = tmp_path / f"{name}.html"
    page_file.write_text(_outputs_page(nb), encoding="utf-8")
    with Chromium(width=1200, height=900, timeout_s=120) as b:
        page, _ = b.open_offline(page_file.as_uri(), "window.outputsReady === true")
        page.wait_for("Array.from(document.querySelectorAll('.plotly-graph-div')).every(d => d._fullLayout)", 60)
        got = page.evaluate("""(() => {
            const divs = Array.from(document.querySelectorAll('.plotly-graph-div'));
            const maps = divs.filter(d => d._fullLayout.geo);
            return {figures: divs.length, drawn: divs.filter(d => d.querySelector('.main-svg')).length,
                    maps: maps.length,
                    land: maps.map(d => d.querySelectorAll('.layer.land path, .layer.coastlines path').length)};
        })()""")
        for k in range(got["maps"]):
            r = page.evaluate(f"""(() => {{ const d = Array.from(document.querySelectorAll('.plotly-graph-div'))
                .filter(d => d._fullLayout.geo)[{k}]; const r = d.getBoundingClientRect();
                return {{x: r.x + window.scrollX, y: r.y + window.scrollY, width: r.width, height: r.height}}; }})()""")
            shot = page.screenshot(artefacts / f"notebook_{name}_map{k}.png", clip={kk: float(v) for kk, v in r.items()})
            a = np.asarray(Image.open(shot).convert("RGB"), np.int16)
            # land and sea drawn, not a blank white frame with markers
            assert (np.abs(a - 255).sum(-1) > 30).mean() > 0.3, f"{name}: map {k} is blank"
        assert page.network_requests() == [], page.network_requests()
        assert page.console_errors() == [], page.console_errors()
    assert got["drawn"] == got["figures"], got
    assert all(n >= 1 for n in got["land"]), got
    return got


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_a_database(name, explore_db, tmp_path, artefacts):
    nb, seconds = _execute(name, {"PLACEMINE_DB": str(explore_db)})
    outs = _outputs(nb)
    assert not [o for o in outs if o.output_type == "error"]
    plots = [o for o in outs if o.output_type == "display_data" and "application/vnd.plotly.v1+json" in o.data]
    expected = {"01_collection": 3, "02_reconstruction": 3, "03_geolocation": 2, "04_summaries": 0}[name]
    assert len(plots) >= expected, name
    if name == "04_summaries":
        from index.store import Store
        from summarize.readers import read_timelapses

        with Store(explore_db, read_only=True) as store:
            summarized = store.has_table("canonical_views") and store.count("canonical_views") > 0
            timelapses = read_timelapses(store)
        html = [o.data.get("text/html", "") for o in outs if o.output_type == "display_data"]
        grids = [h for h in html if "<img" in h and "image/webp" not in h]
        # once summaries exist, every place shows its canonical views as an image grid
        assert bool(grids) == summarized
        # a stored time-lapse plays (its animated WebP embedded) on its time axis
        videos = [h for h in html if "data:image/webp;base64," in h]
        assert bool(videos) == bool(timelapses) and len(plots) == (1 if timelapses else 0)
    assert seconds < 120, f"{name} took {seconds:.0f} s"
    got = _check_figures_offline(name, nb, tmp_path, artefacts)
    assert got["figures"] >= expected
    assert got["maps"] == {"01_collection": 1, "03_geolocation": 1}.get(name, 0), got


def test_collection_notebook_builds_its_own_collection(tmp_path, capfd):
    """Without PLACEMINE_DB the notebook makes and indexes its synthetic collection itself, in
    the user's cache (reused by the next notebook): it left a placemine-demo-* folder in the
    temporary folder per run, and its kernel printed pycolmap's SIGTERM stack trace when
    Jupyter stopped it."""
    import tempfile

    before = set(Path(tempfile.gettempdir()).glob("placemine-demo-*"))
    cache = tmp_path / "cache"
    nb, seconds = _execute("01_collection", {"PLACEMINE_DB": None, "XDG_CACHE_HOME": str(cache)})
    assert not [o for o in _outputs(nb) if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in _outputs(nb) if o.output_type == "stream")
    assert str(cache / "placemine") in text and "place 0" in text
    assert set(Path(tempfile.gettempdir()).glob("placemine-demo-*")) == before
    err = capfd.readouterr().err  # the kernel's own stderr (a child process: captured at the fd)
    assert "SIGTERM" not in err and "stack trace" not in err, err[-2000:]
    print(f"01_collection built and explored its own collection in {seconds:.1f} s (load {os.getloadavg()})")
    # the next notebook finds it built
    nb, seconds2 = _execute("02_reconstruction", {"PLACEMINE_DB": None, "XDG_CACHE_HOME": str(cache)})
    assert not [o for o in _outputs(nb) if o.output_type == "error"] and seconds2 < seconds
