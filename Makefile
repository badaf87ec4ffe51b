# The README's two commands are `make demo` and `make test`; both set up first.
PY ?= python3.11
VENV := .venv
BACKEND := .venv-backend
BPY := $(VENV)/bin/python
BK := $(BACKEND)/bin/python

.PHONY: setup test test-fast test-backend test-blender demo extension bench clean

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
	$(MAKE) --no-print-directory test-blender42

# For development: everything but the tests marked slow (tests/pytest.ini), a few minutes.
test-fast: setup
	$(BK) -m pytest -q -m "not slow" tests/backend
	$(BPY) -m pytest -q -m "not slow" tests/blender

demo: setup
	$(BPY) demo/run_demo.py --out demo_out

extension: setup
	$(BPY) tools/build_extension.py --out build

bench: setup
	$(BK) -m surfacenet_addon bench

clean:
	rm -rf $(VENV) $(BACKEND) build demo_out
	rm -rf $(BLENDER42)

# Blender 4.2 LTS, the manifest's blender_version_min: the bpy 4.2.0 wheel runs a smoke
# subset of tests/blender (registration, panels, fake-worker and modal runs, bad input, the
# extension zip, one real small run, Install Backend offline and cancelled); the full suite
# runs on 5.0 above.
BLENDER42 := .venv-blender42
B42 := $(BLENDER42)/bin/python
SMOKE42 := tests/blender/test_register.py tests/blender/test_panels.py tests/blender/test_run_fake.py \
	tests/blender/test_modal.py tests/blender/test_bad_input.py tests/blender/test_extension.py \
	tests/blender/test_full_run.py::test_reconstruct_live_and_no_torch \
	tests/blender/test_install_backend.py::test_offline_installs_nothing \
	tests/blender/test_install_backend.py::test_preferences_offer_install_and_the_manifest_says_why \
	tests/blender/test_install_backend.py::test_cancel_leaves_nothing \
	tests/blender/test_install_backend.py::test_blender_ending_the_operator_stops_the_install \
	tests/blender/test_install_backend.py::test_check_backend_refuses_an_unfinished_install
.PHONY: test-blender42

$(BLENDER42)/.ok: requirements-blender42.txt
	$(PY) -m venv $(BLENDER42)
	$(B42) -m pip install -q -r requirements-blender42.txt
	touch $@

test-blender42: $(BLENDER42)/.ok $(BACKEND)/.ok
	$(B42) -m pytest -q $(SMOKE42)
