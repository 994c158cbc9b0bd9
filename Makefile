# Two commands set up everything: `make test` and `make demo` (each creates .venv on first use).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: test demo lint bench clean-venv system-deps

test: $(STAMP)
	$(PY) -m pytest

demo: $(STAMP)
	$(VENV)/bin/metrology run jobs/demo.toml

lint: $(STAMP)
	$(VENV)/bin/ruff check metrology tests bench

bench: $(STAMP)
	$(PY) bench/sim_cycle.py
	$(PY) bench/gpis_speed.py

# Open3D links against libusb-1.0 at import time.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian's libusb-1.0-0 (Open3D needs it)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "Open3D needs libusb-1.0. Run: sudo apt-get install libusb-1.0-0   then run make again."; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml | system-deps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

clean-venv:
	rm -rf $(VENV)
