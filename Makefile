# Two entry points for a fresh machine (Debian 12, Python 3.11, root or sudo):
#   make demo   -- the main job
#   make test   -- the test suite
# Both create .venv and install what they need (libLLVM 19 via apt, Python
# packages via pip) when it is missing.
PY      ?= python3
VENV    ?= .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup_system.sh
	bash scripts/setup_system.sh
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VPY) -m mi_shprod demo

test: $(STAMP)
	$(VPY) -m pytest -q tests

bench: $(STAMP)
	$(VPY) -m mi_shprod.bench products

clean:
	rm -rf $(VENV) .cache out
