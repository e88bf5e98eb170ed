# Every target that needs Python makes .venv first, so `make demo` / `make test`
# work on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: venv demo test test-fast test-host test-vcan chromium lint typecheck compare clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,console,browser,dask]'
	touch $(STAMP)

venv: $(STAMP)

# Main job: see README "Quick start".
demo: $(STAMP)
	$(BIN)/ehss-rt demo --out out/demo

lint: $(STAMP)
	$(BIN)/ruff check .

# mypy on src/, drivers/, sim_backend/ (configured in pyproject.toml [tool.mypy])
typecheck: $(STAMP)
	$(BIN)/mypy

# The inner loop, under a minute: unit tests and the quick integration tests. Deselected
# (docs/testing.md): `slow` (real processes, real-time runs, the browser), `netns`
# (private network namespaces), `vcan` (the QEMU VM). `make test` runs them all.
# PYTEST_JOBS: pytest-xdist workers (each test is independent: its own netns, ports from
# the OS, tmp dirs); PYTEST_JOBS=0 runs in this process, one test after the other.
# loadscope: a module's tests go to one worker, in file order (module fixtures: a service,
# a browser page), and a worker that runs dry is given the next module; with xdist's
# default `load` the first quarter of the tests is dealt out at the start and one worker
# ran 106 long tests for 418 s while the other finished its 749 at 238 s (docs/testing.md).
PYTEST_JOBS ?= 2
XDIST := -n $(PYTEST_JOBS) --dist loadscope --no-loadscope-reorder

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow and not netns and not vcan" tests

# Debian's chromium for the browser tests, installed as the vcan suite installs QEMU
# (root + apt-get); otherwise the tests skip naming the command, or fail under CI=true.
chromium:
	@bash tests/browser/install-chromium.sh

test-host: $(STAMP) chromium
	$(BIN)/python -m pytest $(XDIST) --durations=25 -m "not vcan" tests

# vcan suite: on a host with vcan0 it runs directly; otherwise inside a throwaway QEMU VM.
test-vcan: $(STAMP)
	bash tests/vcan/run-suite.sh

test: lint typecheck test-host test-vcan

# The documentation site into out/site, strict: a broken link or anchor, a page missing
# from docs/ or from the nav fails it. tools/docgen/hooks.py generates the reference pages
# from the code and the results pages from docs/results/data/*.json at every build.
.PHONY: docs
DOCS_STAMP := $(VENV)/.docs-installed
$(DOCS_STAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

compare: $(STAMP)
	$(BIN)/ehss-rt compare --suite all --out out/compare

clean:
	rm -rf $(VENV) out .pytest_cache
