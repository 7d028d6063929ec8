# Two commands for a fresh machine (Python 3.11, pip, make): `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install system-deps test-deps bench clean

# open3d's wheel links libusb-1.0; VTK renders off screen through Mesa (EGL), which needs these libraries.
system-deps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ldconfig -p | grep -q 'libEGL.so.1'; then \
		echo "installing system libraries for open3d and headless rendering"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq \
			libusb-1.0-0 libgl1 libegl1 libgomp1 >/dev/null; \
	fi

# The index.html test renders the batch page in a headless browser (about 20 s to install).
test-deps:
	@if ! command -v chromium >/dev/null; then \
		echo "installing chromium for the batch-page rendering test"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq \
			--no-install-recommends chromium >/dev/null; \
	fi

$(STAMP): pyproject.toml
	$(MAKE) system-deps
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

SAMPLES := $(wildcard sample_scans/*.ply sample_scans/*.las sample_scans/*.laz)

DEMO_OUT ?= out

demo: $(STAMP)
	$(PY) sample_scans/make_samples.py --check
	$(VENV)/bin/scanmend batch sample_scans -o $(DEMO_OUT) --overwrite
	@echo "repaired $(words $(SAMPLES)) sample scans into $(DEMO_OUT)/ (meshes, points, reports, previews); open $(DEMO_OUT)/index.html"

test: $(STAMP) test-deps
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf out .pytest_cache
