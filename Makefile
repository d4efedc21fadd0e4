# `make run` and `make test` each bootstrap .venv with $(PYTHON) when it is missing.
PYTHON ?= python3
# The extras `make test` installs; .ci/run adds `cluster` for the cluster tests and `scale` (MKL's Pardiso).
EXTRAS ?= test,detect
comma := ,
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test lint docs bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Stamp files re-install when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(VENV)/.installed-$(subst $(comma),-,$(EXTRAS)): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[$(EXTRAS)]'
	touch $@ $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/python -m advirl

# Lint, format and type checks first: they take seconds, the suite minutes.
lint: $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# Four pytest workers on two cores: many tests wait on a server, a scheduler or a browser
# (CI's suite 11:24-12:49 with four, 12:47 with three, nothing else running); tests that share
# a server, a cluster or a built wheel run on one (tests/shared.py); six workers were slower than
# four (10:46 against 10:09 of pytest, nothing else running).
PYTEST_ARGS ?= -n 4 --dist loadgroup
test: lint
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The docs site (mkdocs.yml), into site/; strict: a broken link or docstring fails it.
docs: $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))
	@$(BIN)/python -c "import mkdocs" 2>/dev/null || $(BIN)/python -m pip install -q -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

clean:
	rm -rf $(VENV) .pytest_cache site
