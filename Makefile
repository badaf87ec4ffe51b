# The README's two commands are `make demo` and `make test`; both set up first.
PY ?= python3.11
VENV := .venv
BACKEND := .venv-backend
BPY := $(VENV)/bin/python
BK := $(BACKEND)/bin/python

.PHONY: setup test test-backend test-blender demo extension bench clean

setup: $(VENV)/.ok $(BACKEND)/.ok

$(VENV)/.ok: requirements-blender.txt
	$(PY) -m venv $(VENV)
	$(BPY) -m pip install -q -r requirements-blender.txt
	touch $@

$(BACKEND)/.ok: requirements-backend.txt
	$(PY) -m venv $(BACKEND)
	$(BK) -m pip install -q -r requirements-backend.txt
	touch $@

test: setup
	$(BK) -m pytest -q tests/backend
	$(BPY) -m pytest -q tests/blender

demo: setup
	$(BPY) demo/run_demo.py --out demo_out

extension: setup
	$(BPY) tools/build_extension.py --out build

bench: setup
	$(BK) -m surfacenet_addon bench

clean:
	rm -rf $(VENV) $(BACKEND) build demo_out
