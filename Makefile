# cbc_cli — every target installs what it needs into .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
CBC    := $(BIN)/cbc

CONFIGS ?= configs/beam-cubic-manifold.yaml

.PHONY: install test run bench paper batch docs gallery clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

DOCS_STAMP := $(VENV)/.installed-docs
$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

# the documentation site, built strictly (a warning is an error) from docs/ into site/
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet
	@echo "site: site/index.html"

# the gallery's figures (docs/gallery/*.png), each made by the command docs/gallery.md gives
gallery: $(STAMP)
	$(BIN)/python tools/gallery.py

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=15

# the main job: the paper's beam-mode Duffing study (section 4.3): S-curves around mode 3,
# the response manifold, FRCs at 1 N and 0.5 N against the model, plots
run: $(STAMP)
	$(CBC) run configs/beam-cubic-manifold.yaml --force
	$(CBC) sweep configs/beam-cubic-manifold.yaml --force 1.0
	$(CBC) manifold results/beam-cubic-manifold.h5 --force 1.0 --force 0.5 --reference \
		--plot results/beam-cubic-manifold-frc.png --csv results/beam-cubic-manifold-frc
	$(CBC) plot results/beam-cubic-manifold.h5 -o results/beam-cubic-manifold-scurves.png
	$(CBC) identify results/beam-cubic-manifold.h5 --overwrite -o results/beam-cubic-identified.yaml \
		--plot results/beam-cubic-identified.png

# several configs, one cbc run each; parallel with make -j (WORKERS processes per run)
WORKERS ?= 1
BATCH_TARGETS := $(addprefix batch/,$(CONFIGS))
.PHONY: $(BATCH_TARGETS)
batch: $(BATCH_TARGETS)
$(BATCH_TARGETS): batch/%: % $(STAMP)
	$(CBC) run $< --force --workers $(WORKERS) --quiet

# the benchmarks (benchmarks/RESULTS.md), then the studies marked slow (kept out of make test's 10 minutes)
bench: $(STAMP)
	$(BIN)/python benchmarks/run.py
	$(BIN)/python -m pytest -q -m slow

# the paper's study: every config under configs/paper/ (in parallel), then the report
PAPER_CONFIGS := $(wildcard configs/paper/*.yaml)
paper: $(STAMP)
	$(MAKE) -j2 batch CONFIGS="$(PAPER_CONFIGS)" WORKERS=1
	$(BIN)/python -m cbc_cli.report --configs configs/paper --out results/paper --workers 2
	@echo "report: results/paper/REPORT.md"

clean:
	rm -rf $(VENV) results site .pytest_cache
