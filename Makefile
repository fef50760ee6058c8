# mnn-torch: `make test` and `make reproduce` work from a clean clone.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# torch comes from the CPU wheel on disk; pinning it first keeps pip from
# resolving `torch>=2.2` to a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
OUT ?= results

.PHONY: install test test-fast reproduce check docs band lint bench clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q $(TORCH_SPEC)
	$(PIP) install -q -e '.[test,onnx,robots,sim,fast,peers]'
	touch $@

test: install
	$(PY) -m pytest -q

# the developer's loop: everything but the tests marked slow (see pyproject.toml)
test-fast: install
	$(PY) -m pytest -q -m "not slow"

reproduce: install
	$(VENV)/bin/mnn reproduce --out $(OUT)

# the reproduction, failing when a deterministic figure leaves configs/reproduce-band.json
check: install
	$(VENV)/bin/mnn reproduce --out $(OUT) --check

# The runs the results tables and the band are made from (seeds, machines):
# docs/reports/. `make docs REPORTS=results/report.json` tables your own run.
REPORTS ?= $(sort $(wildcard docs/reports/reproduce-*.json)) $(wildcard docs/reports/figures-*.json)
# the whole-workspace tables (README, docs/workspace.md) from an `mnn bench --workspace --json` output
WORKSPACE_BENCH ?= $(firstword $(wildcard docs/bench/workspace-*.json))
# the tracking table (docs/control.md) from an `mnn eval --json` report of the seeded network
TRACK_EVAL ?= $(firstword $(wildcard docs/bench/track-*.json))
# the paper's reading q0 = previous, learnable (docs/readings.md) from `mnn eval --json` of configs/paper-seeded.yaml
PAPER_SEEDED_EVAL ?= $(firstword $(wildcard docs/bench/paper-seeded-*.json))
# the criteria bench (`mnn bench --no-planar --criteria-ckpt ... --json`) behind docs/criteria.md's table
CRITERIA_BENCH ?= $(firstword $(wildcard docs/bench/criteria-*.json))
# the paths bench (`mnn bench --no-planar --paths-ckpt ... --json`) behind docs/paths.md's table
PATHS_BENCH ?= $(firstword $(wildcard docs/bench/paths-*.json))
# the collision bench (`mnn bench --no-planar --collision-ckpt ... --json`) behind docs/collision.md's table
COLLISION_BENCH ?= $(firstword $(wildcard docs/bench/collision-*.json))
# the paper's tables (the lab), then the bench's (mnn_cli.bench.tables), then docs/config.md's keys from the config's field comments
docs: install
	$(PY) -m mnn_torch.paper.tables $(foreach r,$(REPORTS),--report $(r)) --results docs/results.md --readme README.md \
		$(if $(TRACK_EVAL),--track $(TRACK_EVAL) --track-doc docs/control.md) \
		$(if $(PAPER_SEEDED_EVAL),--paper-seeded $(PAPER_SEEDED_EVAL) --paper-seeded-doc docs/readings.md)
	$(PY) -m mnn_cli.bench.tables --readme README.md \
		$(if $(WORKSPACE_BENCH),--workspace $(WORKSPACE_BENCH) --workspace-doc docs/workspace.md) \
		$(if $(CRITERIA_BENCH),--criteria $(CRITERIA_BENCH) --criteria-doc docs/criteria.md) \
		$(if $(PATHS_BENCH),--paths $(PATHS_BENCH) --paths-doc docs/paths.md) \
		$(if $(COLLISION_BENCH),--collision $(COLLISION_BENCH) --collision-doc docs/collision.md)
	$(PY) -m mnn_cli.config_doc --doc docs/config.md

# configs/reproduce-band.json from every run in docs/reports/
band: install
	$(VENV)/bin/mnn reproduce --write-band configs/reproduce-band.json $(foreach r,$(sort $(wildcard docs/reports/*.json)),--report $(r))

bench: install
	$(VENV)/bin/mnn bench

lint: install
	$(PIP) install -q ruff 'mypy==2.5.0'
	$(VENV)/bin/ruff check mnn_torch cli tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) $(OUT)
