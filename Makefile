# placemine: `make demo` and `make test` work on a fresh machine (they create .venv themselves).
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
DEMO   ?= demo

.PHONY: install test lint demo bench clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

install: $(BIN)/.installed

lint: install
	$(BIN)/ruff check .

test: install lint
	$(BIN)/python -m pytest -q

demo: install
	rm -rf $(DEMO)
	$(BIN)/placemine synth $(DEMO)/photos --places 3 --per-place 12 --regions 2 --distractors 3 --size 640x480 --seed 1
	$(BIN)/python -m placemine.demo_query holdout $(DEMO)
	$(BIN)/placemine index $(DEMO)/photos --db $(DEMO)/placemine.duckdb
	$(BIN)/python -m placemine.demo_query query $(DEMO)
	$(BIN)/placemine stats --db $(DEMO)/placemine.duckdb

# The long benchmarks (hours on 2 cores; most need ../shared/data). Each prints what it measured
# and writes bench/results/<name>.json (one current result per benchmark; older runs are in git
# history); the last step prints every headline ratio from those runs.
# sfm_mixed runs with --with-pycolmap (about 2 h here) so its ratios have both sides measured.
BENCHES = run_foundation features_extractors retrieval_real retrieval_vocab retrieval_pruning_synth \
          retrieval_pruning_real retrieval_colmap_anchor retrieval_anchor62 retrieval_scale sfm_strecha \
          sfm_synth sfm_mixed summarize_speed summarize_calibrate summarize_synth summarize_mixed \
          explore_mixed geoloc_describe geoloc_synth distractors geoloc_real geoloc_cv geoloc_scale dask_workers incremental \
          incremental_1000 scale pipeline_vs_pycolmap sfm_small_sets sfm_strecha_together retrieval_transfer

# distractors.py keeps its indexed collection here for geoloc_real.py's instance level
DISTRACTORS = /tmp/placemine_distractors

bench: install
	$(BIN)/python -m pytest -q -m bench
	@start=$$(date +%s); for b in $(BENCHES); do \
	  case $$b in \
	    retrieval_pruning_synth) cmd="retrieval_pruning.py --set synth --out bench/results/$$b.json";; \
	    retrieval_pruning_real) cmd="retrieval_pruning.py --set real --pairs stratified --out bench/results/$$b.json";; \
	    sfm_mixed) cmd="sfm_mixed.py --with-pycolmap --json bench/results/sfm_mixed.json";; \
	    sfm_strecha|sfm_synth) cmd="$$b.py --json bench/results/$$b.json";; \
	    distractors) cmd="distractors.py --keep $(DISTRACTORS) --replace --json bench/results/distractors.json";; \
	    geoloc_real) cmd="geoloc_real.py --indexed-db $(DISTRACTORS)/pm.duckdb --json bench/results/geoloc_real.json";; \
	    geoloc_cv) cmd="geoloc_cv.py --db /tmp/placemine_geoloc_real.duckdb --json bench/results/geoloc_cv.json";; \
	    summarize_*) cmd="$$b.py --json bench/results/$$b.json";; \
	    incremental) cmd="incremental.py --photos 240 --out bench/results/incremental.json";; \
	    incremental_1000) cmd="incremental.py --photos 1000 --out bench/results/incremental_1000.json";; \
	    scale) cmd="scale.py --sizes 500,1000,2000,5000 --out bench/results/scale.json";; \
	    *) cmd="$$b.py";; \
	  esac; \
	  echo "== bench/$$cmd"; $(BIN)/python bench/$$cmd || exit 1; done; \
	$(BIN)/python bench/summary.py --since $$start

clean:
	rm -rf $(DEMO) build *.egg-info
