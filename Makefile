# semcli: `make demo` maps the shipped sample session, `make test` runs lint + the test suite.
# Every target installs what it needs, so either works as the first command on a fresh machine.

VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
export NUMBA_THREADING_LAYER := omp

.PHONY: install demo test lint bench sample-data clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@dpkg -s libusb-1.0-0 >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq libusb-1.0-0; }
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: install
	$(VENV)/bin/semcli build-map --out out/demo

lint: install
	$(VENV)/bin/ruff check semcli tests benchmarks sample_data
	$(VENV)/bin/ruff format --check semcli tests benchmarks sample_data

test: lint
	$(PY) -m pytest -q

bench: install
	$(PY) -m pytest -q benchmarks --benchmark-only --benchmark-columns=min,mean,stddev,rounds

sample-data: install
	bash sample_data/make.sh

clean:
	rm -rf out .pytest_cache .ruff_cache .benchmarks
