# augkit — every target sets itself up on a fresh Debian machine and is idempotent.
PYTHON ?= python3
VENV   ?= .venv
# Override for a CUDA build, e.g. `make test TORCH="torch==2.13.0 --index-url ..."`.
TORCH  ?= torch==2.13.0
PYRENDER ?= pyrender==0.1.45
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.augkit-installed
DEMO_OUT ?= out/demo

.PHONY: setup sysdeps demo test bench shape-space clean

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

$(STAMP): pyproject.toml Makefile
	$(MAKE) sysdeps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e ".[test]"
	$(BIN)/pip install -q --no-deps $(PYRENDER)
	touch $@

demo: $(STAMP)
	mkdir -p $(DEMO_OUT)
	for f in 000001 000004 000008; do \
	  $(BIN)/augkit inspect data/kitti --frame $$f --out $(DEMO_OUT)/inspect_$$f.png || exit 1; \
	done
	$(BIN)/augkit evaluate --gt tests/eval/golden/gt --pred tests/eval/golden/pred \
	  --json $(DEMO_OUT)/eval_golden.json --plot $(DEMO_OUT)/recall_golden.png
	$(BIN)/augkit shape-space show --out $(DEMO_OUT)/shape_space.png

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache

# The bundled shape space: 8 CC0 cars + 52 parametric cars -> TSDFs -> autoencoder (a few minutes on 2 cores).
SHAPE_SPACE ?= data/shape_space/default.npz
shape-space: $(STAMP)
	$(BIN)/augkit shape-space build --models bundled --out $(SHAPE_SPACE)
	$(BIN)/augkit shape-space show $(SHAPE_SPACE) --out out/shape_space.png
