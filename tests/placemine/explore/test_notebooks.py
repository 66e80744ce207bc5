"""The notebooks run, top to bottom, with nbclient (as CI does), and are stored without outputs."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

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


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_on_a_database(name, explore_db):
    nb, seconds = _execute(name, {"PLACEMINE_DB": str(explore_db)})
    outs = _outputs(nb)
    assert not [o for o in outs if o.output_type == "error"]
    plots = [o for o in outs if o.output_type == "display_data" and "application/vnd.plotly.v1+json" in o.data]
    expected = {"01_collection": 3, "02_reconstruction": 3, "03_geolocation": 2, "04_summaries": 0}[name]
    assert len(plots) >= expected, name
    if name == "04_summaries":
        from index.store import Store

        with Store(explore_db, read_only=True) as store:
            summarized = store.has_table("canonical_views") and store.count("canonical_views") > 0
        grids = [o for o in outs if o.output_type == "display_data" and "<img" in o.data.get("text/html", "")]
        # once summaries exist, every place shows its canonical views as an image grid
        assert bool(grids) == summarized
    assert seconds < 120, f"{name} took {seconds:.0f} s"


def test_collection_notebook_builds_its_own_collection():
    """Without PLACEMINE_DB the notebook makes and indexes its synthetic collection itself."""
    nb, seconds = _execute("01_collection", {"PLACEMINE_DB": None})
    assert not [o for o in _outputs(nb) if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in _outputs(nb) if o.output_type == "stream")
    assert "placemine-demo-" in text and "place 0" in text
    print(f"01_collection built and explored its own collection in {seconds:.1f} s (load {os.getloadavg()})")
