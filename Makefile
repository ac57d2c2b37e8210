# Set-up on a fresh machine: `make demo` then `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install browser demo test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU build of torch first (a bare requirement would pull a CUDA build).
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[predict,fusion,stats,test,bench]'
	# compile the numba kernels now, not on the first imukin ik / fuse (docs/benchmarks.md, "First use")
	$(BIN)/python -m imukin.apps.precompile
	touch $(STAMP)

demo: install
	$(BIN)/imukin demo

# Debian's chromium for the report's browser tests (tests/report/test_report_browser.py), from the
# package registry; playwright drives it by its path (no browser download). Already on PATH: nothing to do;
# root: apt-get; otherwise passwordless sudo; otherwise one message saying what to install.
APT_CHROMIUM := apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium
browser:
	@if command -v chromium >/dev/null 2>&1; then \
	  :; \
	elif ! command -v apt-get >/dev/null 2>&1; then \
	  echo "make browser: chromium is not on PATH and there is no apt-get: install a Chromium (Debian/Ubuntu package 'chromium') so that 'chromium' is on PATH, then rerun" >&2; exit 1; \
	elif [ "$$(id -u)" = 0 ]; then \
	  $(APT_CHROMIUM); \
	elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then \
	  sudo -n sh -c '$(APT_CHROMIUM)'; \
	else \
	  echo "make browser: chromium is not on PATH and user $$(id -un) can neither apt-get (not root) nor sudo without a password: run 'sudo apt-get install chromium' (Debian's package), then rerun" >&2; exit 1; \
	fi

test: install browser
	$(BIN)/python -m pytest -rs  # -rs: list every skip (CI=true makes a missing reference fail)

bench: install
	$(BIN)/python benchmarks/bench_ik.py

clean:
	rm -rf $(VENV) imukin-demo
