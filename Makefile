# graspfusion: `make demo` and `make test` are the two-command quick start.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO_OUT ?= out/demo
DEMO_ARGS ?=
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup test test-slow demo bench vision clean

setup: $(STAMP)

# torch goes first and pinned: on these machines 2.13.0 is a CPU build on local disk, and an
# unpinned torch pulled in by the project would fetch a multi-GB CUDA build.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

# the main job until the closed-loop protocol lands: grasp check, preshape times, egocentric
# views and a report (scripts/demo.py --help); e.g. make demo DEMO_ARGS="--objects die --trials 1"
demo: setup
	$(PY) scripts/demo.py --out $(DEMO_OUT) $(DEMO_ARGS)

bench: setup
	$(PY) scripts/bench_sim.py --json out/bench_sim.json
	$(PY) scripts/bench_emg.py --json out/bench_emg.json
	$(PY) scripts/bench_vision.py --json out/bench_vision.json

# trains the grasp-type detector; VISION_PRESET=paper is the one the mAP target is checked on
# (about 50 min on 2 cores: 9,500 rendered frames, 8,000 training iterations)
VISION_PRESET ?= quick
vision: setup
	$(PY) scripts/train_vision.py --preset $(VISION_PRESET) --out out/vision_$(VISION_PRESET)

clean:
	rm -rf $(VENV) out build *.egg-info
