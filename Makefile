# Two commands on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test venv sysdeps clean bench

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
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[dev,sim,mocap]'
	@touch $(STAMP)

venv: sysdeps $(STAMP)

demo: venv
	$(VENV)/bin/fallrisk demo --out demo_out

test: venv
	$(VPY) -m pytest -q tests

bench: venv
	$(VPY) scripts/bench_score.py

clean:
	rm -rf $(VENV) demo_out .pytest_cache
