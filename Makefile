# layertm: `make run` and `make test` set themselves up (a .venv with the pinned dependencies).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install run lint test test-fast tables bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	@echo "layertm service on http://127.0.0.1:8000 -- interactive API docs: http://127.0.0.1:8000/docs (Ctrl-C stops)"
	$(BIN)/layertm serve

# The checkers (configured in pyproject.toml): ruff's lint rules over the tree, mypy over the
# three packages. `make test` runs them first.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

# scripts/system_deps.sh installs the Debian packages of the GLSL and /docs tests when it can
# (root and apt-get); elsewhere those tests are skipped and say why.
test: lint
	bash scripts/system_deps.sh
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

tables: $(STAMP)
	$(BIN)/python scripts/make_tables.py

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
