# palpate: the two commands a user needs, each setting up .venv when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench chromium clean-venv

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip "setuptools>=77" wheel
	$(BIN)/python -m pip install --quiet -e '.[all,test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/palpate demo

# the headless Chromium (an npm package) that tests/test_report_browser.py checks report pages in
chromium: $(STAMP)
	$(BIN)/python tools/fetch_chromium.py

# on every core (pytest-xdist), a test file per worker so module fixtures are built once
test: $(STAMP) chromium
	$(BIN)/python -m pytest -q -n auto --dist loadfile

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

clean-venv:
	rm -rf $(VENV)
