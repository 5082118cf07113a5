# graspfusion: `make demo` and `make test` are the two-command quick start.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO_OUT ?= out/demo
DEMO_ARGS ?=
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup test test-slow mutate demo grasp-demo protocol-paper bench vision detector-asset clean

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

# mutation testing of the modules the numbers stand on ([tool.mutmut] in pyproject.toml; several
# hours on 2 cores the first time, re-runs test only what changed); sim/trial.py is mutated in its
# judging only (the stepper is exercised by the closed-loop tests, which are too slow to run per
# mutant). Scores per module: out/mutation_score.json; survivors explained in tests/MUTANTS.md
MUTATE_SCOPE ?= "intent.*" "sim.hand.*" "sim.grasp_check.*" "sim.protocol.*" "sim.trial.x_judge*" "sim.trial.x__tilt_deg*"
mutate: setup
	$(PY) -m pip install --quiet -e '.[test,mutate]'
	MUJOCO_GL=egl $(VENV)/bin/mutmut run --max-children 2 $(MUTATE_SCOPE)
	$(PY) scripts/mutation_score.py --json out/mutation_score.json

# the main job: the closed-loop protocol on the quick preset (1 subject, one object per grasp
# label, both sessions) with the committed detector; report, figures and example videos in
# out/demo (scripts/run_protocol.py --help); e.g. make demo DEMO_ARGS="--fusion paper bayes_filter"
demo: setup
	$(PY) scripts/run_protocol.py --preset quick --out $(DEMO_OUT) $(DEMO_ARGS)

# the scripted grasp check with its egocentric contact sheet (the demo before the closed loop)
grasp-demo: setup
	$(PY) scripts/demo.py --out out/grasp_demo

# the paper preset: 5 subjects x 54 objects x 2 sessions, closed loop (about 40 min on 2 cores)
protocol-paper: setup
	$(PY) scripts/run_protocol.py --preset paper --out out/protocol_paper

bench: setup
	$(PY) scripts/bench_sim.py --json out/bench_sim.json
	$(PY) scripts/bench_emg.py --json out/bench_emg.json
	$(PY) scripts/bench_vision.py --json out/bench_vision.json
	$(PY) scripts/bench_loop.py --json out/bench_loop.json
	$(PY) scripts/bench_session_io.py --json out/bench_session_io.json
	$(PY) scripts/bench_session_bags.py --json out/bench_session_bags.json
	$(PY) scripts/bench_live.py --json out/bench_live.json
	$(PY) scripts/bench_live.py --vision --json out/bench_live_vision.json

# trains the grasp-type detector; VISION_PRESET=paper is the one the mAP target is checked on
# (about 50 min on 2 cores: 9,500 rendered frames, 8,000 training iterations)
VISION_PRESET ?= quick
vision: setup
	$(PY) scripts/train_vision.py --preset $(VISION_PRESET) --out out/vision_$(VISION_PRESET)

# retrain the committed detector (the paper preset) and put it where the protocol run loads it
detector-asset:
	$(MAKE) vision VISION_PRESET=paper
	cp out/vision_paper/detector.pt out/vision_paper/vision_report.json assets/models/

clean:
	rm -rf $(VENV) out build mutants *.egg-info
