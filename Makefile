# Two commands do all of the set-up on a fresh machine with python3 and make:
#   make run    create .venv if missing, install, start the platform
#   make test   create .venv if missing, install, ruff, mypy, pytest
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: run test test-busy lint typecheck unit bench fuzz clean tools kernels bytecode

# The console's end-to-end test drives `omnilab up` in tmux, as a person would; install it from
# the system's packages if it is missing (as root, e.g. in CI), or say how.
tools:
	@command -v tmux >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && apt-get install -y -qq tmux >/dev/null; \
	  else echo "tmux is needed by the console's tests: install it (e.g. sudo apt-get install tmux)"; exit 1; fi; }

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The 1 ms paths' modules compiled by mypyc in place (omnilab/kernels.py), again whenever one of
# them changes; without a C compiler the pure modules run (the build says so and does not fail).
KERNEL_SOURCES := omnilab/geometry.py link/bus.py ipc1_control/kinematics.py \
	ipc1_control/pid.py ipc1_control/servo_loop.py ipc1_control/overload.py ipc1_control/flight.py \
	sim/motor.py sim/plant.py omnilab/runtime.py link/line.py link/endpoint.py ipc1_control/bases.py \
	ipc1_control/mission.py ipc1_control/executive.py sim/sonar.py sim/process.py \
	ipc2_sonar/schedule.py ipc2_sonar/core.py omnilab_app/virtual.py
KSTAMP := $(VENV)/.kernels-stamp
$(KSTAMP): $(STAMP) $(KERNEL_SOURCES) omnilab/kernels.py
	$(BIN)/python -c 'import sys, omnilab.kernels as k; sys.exit(k.main(["build"]))' \
	  || echo "(the pure Python modules run)"
	touch $(KSTAMP)

kernels: $(KSTAMP)

# The byte-code of the project's own modules, brought up to date (compileall skips what is
# current): an editable install writes none, and where PYTHONDONTWRITEBYTECODE is set (CI, this
# machine) every process would compile every module it imports again, ~0.25 s a host start.
PACKAGES := omnilab link missions sim ipc1_control ipc2_sonar tui foxglove_live ros2_bridge \
	omnilab_app bench fuzz
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q $(PACKAGES)

run: $(STAMP) $(KSTAMP) bytecode
	$(BIN)/omnilab up

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP) $(KSTAMP) bytecode tools
	$(BIN)/pytest $(PYTEST_ARGS)

test: lint typecheck unit

# The unit step of `make test` with one CPU-bound process beside it (issue #11: the suite must
# pass on a loaded 2-core machine too). The hog starts first and is killed on any exit (trap).
test-busy: $(STAMP) $(KSTAMP) bytecode tools
	@$(BIN)/python -c "while True: pass" & hog=$$!; \
	trap 'kill $$hog 2>/dev/null || true' EXIT; trap 'exit 130' INT TERM HUP; \
	echo "make test-busy: CPU-bound process $$hog beside the tests"; \
	$(BIN)/pytest $(PYTEST_ARGS)

bench: $(STAMP) $(KSTAMP) bytecode
	$(BIN)/python -m bench

# Coverage-guided fuzzing of the serial line's receive side (fuzz/serial_rx.py) for FUZZ_S
# seconds: new inputs go to a scratch folder, the kept corpus is read only; an input that breaks
# a property is written as crash-* here: add it to fuzz/corpus/serial_rx with the fix.
FUZZ_S ?= 300
fuzz: $(STAMP)
	mkdir -p .fuzz-scratch
	$(BIN)/python -m fuzz serial_rx .fuzz-scratch fuzz/corpus/serial_rx -max_total_time=$(FUZZ_S)

clean:
	test ! -x $(BIN)/python || $(BIN)/python -c 'import omnilab.kernels as k; k.main(["clean"])'
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache .fuzz-scratch
