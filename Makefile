# Two commands on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint browser venv sysdeps clean bench

sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing libusb-1.0-0 (needed by Open3D)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1)) \
	      || { echo "error: could not install libusb-1.0-0; install the Debian package libusb-1.0-0 (Open3D needs it) and rerun" >&2; exit 1; }; \
	  else \
	    echo "error: Open3D needs the system library libusb-1.0: run 'sudo apt-get install libusb-1.0-0' and rerun" >&2; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip "setuptools>=77"
	$(VPY) -m pip install -q -e '.[dev,sim,mocap,cluster]'
	@touch $(STAMP)

venv: sysdeps $(STAMP)

demo: venv
	$(VENV)/bin/fallrisk demo --out demo_out

test: venv
	$(VPY) -m pytest -q -n auto --dist loadscope --durations=20 tests

# ruff over the repo (rules in pyproject.toml) and pyright (basic) over fallrisk_jax/engine.
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/basedpyright --pythonpath $(VPY)

# headless Chromium, for tests/test_report_html.py's screenshot of report.html (skipped without it).
browser:
	@if command -v chromium >/dev/null 2>&1; then echo "chromium is installed"; \
	elif [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then \
	  apt-get update -qq && apt-get install -y -qq chromium; \
	else echo "error: install Debian's chromium package (sudo apt-get install chromium) and rerun" >&2; exit 1; fi

bench: venv
	$(VPY) scripts/bench_score.py

clean:
	rm -rf $(VENV) demo_out .pytest_cache
