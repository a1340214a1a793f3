# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each creates the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench evaluate photos lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first and pinned, so nothing can resolve it to a CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rig demo

test: $(STAMP)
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
evaluate: $(STAMP)
	$(PY) -m inference.evaluate --data data

# Natural photographs for training and the photograph held-out sets (inference.photos): Debian's wallpaper
# packages, installed as root (CI can; nothing is fetched at run time).
photos:
	apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends mate-backgrounds plasma-workspace-wallpapers

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV)
