# Two entry points for a fresh machine (Debian 12, Python 3.11, root or sudo):
#   make demo   -- the main job
#   make test   -- the test suite
# Both create .venv and install what they need (libLLVM 19 via apt, Python
# packages via pip) when it is missing.
PY      ?= python3
VENV    ?= .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed

.PHONY: setup demo test bench mutants clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup_system.sh
	bash scripts/setup_system.sh
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# CPU PyTorch for the torch interop test, for the tests only (scripts/install_torch.sh)
TORCH := $(VENV)/.torch
$(TORCH): $(STAMP) scripts/install_torch.sh
	bash scripts/install_torch.sh $(VPY)
	touch $(TORCH)

demo: $(STAMP)
	$(VPY) -m mi_shprod demo

test: $(STAMP) $(TORCH)
	$(VPY) -m pytest -q tests

bench: $(STAMP)
	$(VPY) -m mi_shprod.bench products

# Mutation testing of the rule modules (docs/testing.md); MUTANTS=... picks modules
# of scripts/mutants.py (default: resolution rotation passes orders changes, all of MODULES).
MUTANTS ?=
mutants: $(STAMP)
	$(VPY) -c "import mutmut" 2>/dev/null || $(VPY) -m pip install -q -e '.[test,mutants]'
	$(VPY) scripts/mutants.py $(MUTANTS)

clean:
	rm -rf $(VENV) .cache out
