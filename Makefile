# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each creates the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench evaluate system-packages lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first and pinned, so nothing can resolve it to a CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rig demo

test: $(STAMP) system-packages
	$(PY) -m pytest -q
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,bench]'
	$(PY) benchmarks/bench_decode.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_record.py
	$(PY) benchmarks/bench_correct.py
	$(PY) benchmarks/bench_demo.py

# The held-out sets and the evaluation table of the bundled model (fixed seeds: same numbers for everyone).
evaluate: $(STAMP) system-packages
	$(PY) -m inference.evaluate --data data

# Debian packages some tests and the training use: chromium opens the report page in the browser test
# (tests/test_report.py); the wallpaper collections are the natural photographs of the photograph sets
# (inference.photos). Installed as root where apt-get exists, without recommends; elsewhere one line names
# the command and those tests skip, naming it too. Nothing is installed when all are present.
SYSTEM_PACKAGES := chromium mate-backgrounds plasma-workspace-wallpapers
system-packages:
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | \
	    grep -q 'ok installed' || printf '%s ' $$p; done); \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then \
	    echo "make: $$missing not installed (needs root and apt-get: sudo make system-packages);" \
	         "the browser and photograph tests will skip"; exit 0; fi; \
	echo "make: installing Debian packages $$missing(about a minute, once)"; \
	if ! { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
	        $$missing; } >/dev/null 2>&1; then \
	    echo "make: could not install $$missing(apt-get failed); the browser and photograph tests will skip"; fi

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV)
