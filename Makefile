# Everything the project needs is installed by these targets into .venv.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: setup demo test check lint typecheck unit fast clean

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[all]'
	touch $(STAMP)

setup: $(STAMP)

## The main job on built-in defaults. First the tests that name a property of the spec (the
## traceability matrix lists them: assurance --list-tests) run into $(OUT)/junit.xml, the
## assurance case's test evidence; a failing one shows red in the case, it does not stop the demo.
DEMO_SPEC ?= electrode-implantation-v1
demo: setup
	mkdir -p $(OUT) && rm -f $(OUT)/junit.xml
	tests="$$($(BIN)/medvla-safety assurance $(DEMO_SPEC) --list-tests)" && test -n "$$tests" \
	  && MUJOCO_GL=egl $(BIN)/python -m pytest -q -p no:randomly -p no:cacheprovider -n 0 \
	    --junitxml=$(OUT)/junit.xml $$tests \
	  || echo "demo: a test that names a property failed or did not run; the case shows it red"
	MUJOCO_GL=egl $(BIN)/medvla-safety demo --spec $(DEMO_SPEC) --out $(OUT)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

## Every test; the 25 slowest are listed at the end of the output, and a test that runs past
## the per-test timeout (pyproject.toml: [tool.pytest.ini_options] timeout) fails.
unit: setup
	MUJOCO_GL=egl $(BIN)/python -m pytest -n 2 --durations=25

## The tests not marked slow, with the same timeout and durations.
fast: setup
	MUJOCO_GL=egl $(BIN)/python -m pytest -n 2 -m "not slow" --durations=25

## Lint, type-check and run every test (slow ones included): what CI runs.
test: lint typecheck unit

## Lint, type-check and the fast tests: the check to run before a commit.
check: lint typecheck fast

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache .hypothesis
