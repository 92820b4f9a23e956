# augkit — every target sets itself up on a fresh Debian machine and is idempotent.
PYTHON ?= python3
VENV   ?= .venv
# Any torch 2.x; changing TORCH re-installs torch (the stamp file is named after its value):
#   CPU only: make test TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
#   CUDA:     make test TORCH="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128"
TORCH  ?= torch==2.13.0
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.augkit-installed
TORCH_STAMP := $(VENV)/.torch-$(shell printf '%s' '$(TORCH)' | tr -c 'A-Za-z0-9.=+_-' '_')
DEMO_OUT ?= out/demo

.PHONY: setup sysdeps demo test bench shape-space clean wheel-check

setup: $(STAMP)

# OSMesa is the fallback offscreen GL backend (EGL through Mesa needs no apt step).
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    (apt-get install -y -qq libosmesa6 >/dev/null 2>&1 || \
	     (apt-get update -qq && apt-get install -y -qq libosmesa6 >/dev/null)) || \
	     echo "warning: could not install libosmesa6; EGL will be used"; \
	  else echo "note: libosmesa6 not installed (not root); EGL will be used"; fi; \
	fi

# Debian's python3 has no ensurepip without python3-venv: install it when venv fails (as root).
$(BIN)/python:
	@$(PYTHON) -m venv $(VENV) || { \
	  rm -rf $(VENV); \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    v=$$($(PYTHON) -c 'import sys; print("%d.%d" % sys.version_info[:2])'); \
	    echo "installing python$$v-venv (python3 -m venv failed)"; \
	    (apt-get install -y -qq python$$v-venv >/dev/null 2>&1 || \
	     (apt-get update -qq && apt-get install -y -qq python$$v-venv >/dev/null) || \
	     apt-get install -y -qq python3-venv >/dev/null) && $(PYTHON) -m venv $(VENV); \
	  else echo "error: $(PYTHON) -m venv failed; install python3-venv (apt-get install python3-venv)" >&2; exit 1; fi; }

# Re-run whenever TORCH changes: a different value is a different stamp file. Uninstall first,
# because pip keeps an installed 2.13.0+cpu for a "torch==2.13.0" from a CUDA index.
$(TORCH_STAMP): | $(BIN)/python
	$(BIN)/pip install -q --upgrade pip
	rm -f $(VENV)/.torch-*
	-$(BIN)/pip uninstall -y -q torch 2>/dev/null
	$(BIN)/pip install -q $(TORCH)
	printf '%s\n' '$(TORCH)' > $@

# pyrender 0.1.45 (installed with --no-deps before pyrender2) owns the same `pyrender` folder as
# pyrender2: take it out first, or removing either later deletes the other's files.
$(STAMP): pyproject.toml Makefile $(TORCH_STAMP)
	$(MAKE) sysdeps
	if $(BIN)/pip show -q pyrender >/dev/null 2>&1; then $(BIN)/pip uninstall -y -q pyrender; fi
	$(BIN)/pip install -q -e ".[all,test,cluster]"
	touch $@

demo: $(STAMP)
	mkdir -p $(DEMO_OUT)
	for f in 000001 000004 000008; do \
	  $(BIN)/augkit inspect data/kitti --frame $$f --out $(DEMO_OUT)/inspect_$$f.png || exit 1; \
	done
	$(BIN)/augkit evaluate --gt tests/eval/golden/gt --pred tests/eval/golden/pred \
	  --json $(DEMO_OUT)/eval_golden.json --plot $(DEMO_OUT)/recall_golden.png
	$(BIN)/augkit shape-space show --out $(DEMO_OUT)/shape_space.png
	# annotate-shapes -> extract-meshes -> render on the bundled frames with the bundled shape
	# space; previews (before / after, histogram) in $(DEMO_OUT)/augmented/preview/
	$(BIN)/augkit build-dataset --kitti data/kitti --out $(DEMO_OUT)/augmented --num-cars 3 --preview

# Lint first (seconds): line length, unused imports, import order, formatting (pyproject's [tool.ruff]).
# Then the tests, TEST_JOBS test files at a time (pytest-xdist; each file's tests and module
# fixtures in one process): `make test TEST_JOBS=1` runs them in this process, one after another.
TEST_JOBS ?= 2
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q tests $(if $(filter 1,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadfile)

bench: $(STAMP)
	@export AUGKIT_APOLLOSCAPE=$${AUGKIT_APOLLOSCAPE:-$(CURDIR)/../shared/data/car_models/apolloscape_license_unclear}; for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out build .pytest_cache

# The bundled shape space: 8 CC0 cars (weight 3) + 100 parametric cars -> TSDFs -> autoencoder, 1600 steps of 16
# (minutes on 2 free cores; same seed, same bytes).
SHAPE_SPACE ?= data/shape_space/default.npz
shape-space: $(STAMP)
	$(BIN)/augkit shape-space build --models bundled --out $(SHAPE_SPACE)
	$(BIN)/augkit shape-space show $(SHAPE_SPACE) --out out/shape_space.png

# The wheel, installed into a fresh venv outside the checkout, finds its bundled data
# (KITTI frames, shape space): what `pip install .` gives a user. First the base install
# (inspect + evaluate, no torch), then the `shape` extra. Reuses pip's cache and TORCH.
WHEEL_DIR ?= out/wheel
wheel-check: $(STAMP)
	rm -rf $(WHEEL_DIR) build && mkdir -p $(WHEEL_DIR)
	$(BIN)/pip wheel -q --no-deps -w $(WHEEL_DIR) .
	$(PYTHON) -m venv $(WHEEL_DIR)/venv
	$(WHEEL_DIR)/venv/bin/pip install -q "$$(ls $(WHEEL_DIR)/augkit-*.whl)"
	w=$$(realpath $(WHEEL_DIR)); tmp=$$(mktemp -d); cd $$tmp && \
	  $$w/venv/bin/python -c 'import augkit.resources as r, importlib.util as u, sys; p = r.bundle_root(); print("bundle root:", p); sys.exit("not the wheel copy" if "site-packages" not in str(p) else "torch in the base install" if u.find_spec("torch") else 0)' && \
	  $$w/venv/bin/augkit inspect --frame 000008 --out $$tmp/inspect.png && \
	  labels=$$($$w/venv/bin/python -c 'import augkit.resources as r; print(r.bundled_kitti_root() / "training" / "label_2")') && \
	  mkdir pred && for f in $$labels/*.txt; do sed 's/$$/ 1.0000/' $$f > pred/$$(basename $$f); done && \
	  $$w/venv/bin/augkit evaluate --gt $$labels --pred pred | tail -1 && \
	  test -s $$tmp/inspect.png && rm -rf $$tmp
	# Each command of an extra, on the base install: one line naming the extra, exit 2, nothing written.
	w=$$(realpath $(WHEEL_DIR)); tmp=$$(mktemp -d); cd $$tmp && \
	  for c in "shape-space show --out o/s.png:shape" "annotate-shapes --kitti k --out o/S.jsonl:shape" \
	           "render --kitti k --meshes m --out o/R:render" "train --data k --out o/T:train"; do \
	    args=$${c%:*}; extra=$${c##*:}; \
	    $$w/venv/bin/augkit $$args 2> err; rc=$$?; \
	    if [ $$rc != 2 ] || [ $$(wc -l < err) != 1 ] || ! grep -q "^augkit: error: .*pip install 'augkit\[$$extra\]'$$" err \
	       || [ -e o ]; then echo "wheel-check: augkit $$args on the base install (exit $$rc):"; cat err; exit 1; fi; \
	    echo "base install: augkit $${args%% -*}: $$(cat err)"; \
	  done && rm -rf $$tmp
	$(WHEEL_DIR)/venv/bin/pip install -q $(TORCH)
	$(WHEEL_DIR)/venv/bin/pip install -q "$$(ls $(WHEEL_DIR)/augkit-*.whl)[shape]"
	w=$$(realpath $(WHEEL_DIR)); tmp=$$(mktemp -d); cd $$tmp && \
	  $$w/venv/bin/augkit shape-space show --out $$tmp/space.png && \
	  test -s $$tmp/space.png && rm -rf $$tmp && echo "wheel-check: ok"
	# The render extra: `[all]` in one pip step (pyrender2, no --no-deps step), then one bundled
	# frame through build-dataset on the backend augkit picks, and `augkit render` of it again
	# with OSMesa forced (where libOSMesa is installed): each must insert a car.
	$(WHEEL_DIR)/venv/bin/pip install -q "$$(ls $(WHEEL_DIR)/augkit-*.whl)[all]"
	w=$$(realpath $(WHEEL_DIR)); tmp=$$(mktemp -d); cd $$tmp && \
	  k=$$($$w/venv/bin/python -c 'import augkit.resources as r; print(r.bundled_kitti_root())') && \
	  cars='import json, sys; n = sum(len(json.loads(l)["cars"]) for l in open(sys.argv[1])); print(sys.argv[2], n, "cars"); sys.exit(n == 0)' && \
	  $$w/venv/bin/augkit build-dataset --kitti $$k --out a --frames 000008 --num-cars 2 && \
	  $$w/venv/bin/python -c "$$cars" a/manifest.jsonl "render extra, $$($$w/venv/bin/python -c 'import augkit.render as r; print(r.select_backend())'):" && \
	  if ldconfig -p | grep -q libOSMesa; then \
	    PYOPENGL_PLATFORM=osmesa $$w/venv/bin/augkit render --kitti $$k --meshes a/MESHLIB --out b --frames 000008 --num-cars 2 && \
	    $$w/venv/bin/python -c "$$cars" b/manifest.jsonl "render extra, osmesa:"; \
	  else echo "note: libOSMesa not installed: OSMesa not checked"; fi && \
	  rm -rf $$tmp && echo "wheel-check: render extra ok"
