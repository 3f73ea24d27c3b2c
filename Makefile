# Reproduction of "Position Stabilization of a Stewart Platform: HOSM Observers Based Approach".
# Every recipe calls .venv/bin/python -m ...: each recipe line runs in its own shell.
PYTHON_BOOT ?= python3
VENV        := .venv
PY          := $(VENV)/bin/python
KERNEL      := stewart
NOTEBOOKS   := $(sort $(wildcard notebooks/[0-9][0-9]_*.ipynb)) notebooks/explore.ipynb
export MPLBACKEND := agg
export PYTHONHASHSEED := 0

.DEFAULT_GOAL := reproduce
.PHONY: reproduce run-notebooks test suite unit unit-generic nbval params bench lab lock strip record clean kernel test-browser test-lab test-report report mjcf

# The environment is a stamp: rebuilt only when the lock (or the package metadata) changes. uv (pinned
# with its hash in requirements-bootstrap.txt) installs the hashed lock; a lock file serializes
# concurrent set-ups; pip is the fallback where uv cannot run (STEWART_INSTALLER=pip forces it).
$(VENV)/.stamp: environment.lock pyproject.toml requirements-bootstrap.txt tools/setup_venv.py
	$(PYTHON_BOOT) tools/setup_venv.py --venv $(VENV)

kernel: $(VENV)/.stamp

## make reproduce [FORCE=1]: run every notebook whose inputs changed (FORCE=1: all), write figures/, results/
## and results/summary.md, and compare every checked cell with the committed notebook
## (stages: the set-up, then the notebooks; a time table at the end, also in build/timings/reproduce-stages.json)
reproduce:
	@exec $(PYTHON_BOOT) tools/stages.py --timings reproduce-stages kernel "run-notebooks $(if $(FORCE),FORCE=1)"

run-notebooks: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.pipeline reproduce $(if $(FORCE),--force) $(NOTEBOOKS)

## make test: unit tests, notebooks under nbval, one non-default run of each, the browser tests
## (stages in order, a time table at the end; the report the browser tests read is built from nbval's run).
## The non-default runs: where a browser is here, the Lab stage runs each notebook with its test set and
## checks what a papermill parameter run checks, so the suite does not run them twice (LAB_RUNS_TEST_SETS)
CHROMIUM     := /usr/bin/chromium
CHROMEDRIVER := /usr/bin/chromedriver
HAVE_BROWSER := $(and $(wildcard $(CHROMIUM)),$(wildcard $(CHROMEDRIVER)))
test:
	@exec $(PYTHON_BOOT) tools/stages.py kernel "suite $(if $(HAVE_BROWSER),LAB_RUNS_TEST_SETS=1)" test-lab \
	    "test-report REPORT_FROM=build/nbval"

# unit tests, doctests, nbval and the parameter runs (tests/pipeline/test_parameter_runs.py: make params) in one
# pool of workers, without a wait between them; a notebook's cells stay on one worker (tests/nbval_executed.py)
suite: $(VENV)/.stamp
	rm -rf build/nbval
	STEWART_LAB_RUNS_TEST_SETS=$(LAB_RUNS_TEST_SETS) \
	$(PY) -m pytest -q -p no:cacheprovider -p tests.nbval_executed -n $(or $(TEST_JOBS),auto) --dist loadgroup \
	    --durations=20 --doctest-modules stewart tests --ignore=tests/browser --nbval-lax --nbval-current-env \
	    --nbval-sanitize-with notebooks/sanitize.cfg $(NOTEBOOKS)

# the unit tests and every docstring example, spread over the cores (pytest-xdist)
unit: $(VENV)/.stamp
	$(PY) -m pytest tests -q --ignore=tests/browser -n $(or $(TEST_JOBS),auto) --dist worksteal -p no:cacheprovider
	$(PY) -m pytest --doctest-modules stewart -q -p no:cacheprovider

# the same unit tests with the specializer out of the way (STEWART_SPECIALIZE=0: every run takes the generic loop)
unit-generic: $(VENV)/.stamp
	STEWART_SPECIALIZE=0 $(PY) -m pytest tests -q --ignore=tests/browser -n $(or $(TEST_JOBS),auto) --dist worksteal -p no:cacheprovider

# nbval runs the clean source notebooks; their outputs go to build/nbval, never to figures/ or results/,
# and the executed copies too (tests/nbval_executed.py), so that the report need not run them again
nbval: $(VENV)/.stamp
	rm -rf build/nbval
	$(PY) -m pytest -q -p no:cacheprovider -p tests.nbval_executed --nbval-lax \
	    --nbval-current-env --nbval-sanitize-with notebooks/sanitize.cfg $(NOTEBOOKS)

params: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.pipeline params $(NOTEBOOKS)

## make report: build/report/index.html, offline (runs make reproduce first when its outputs are missing or stale)
report: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.report

## make bench [PARTS="ensemble ..."]: the engine against C and the searches against PSY-TaLiRo (all parts: about
## 90 minutes on 2 cores, most of it the falsification race (4 methods, 20 trials, 2 radii); parts: paper derived
## ensemble platform heldout search falsification startup; heldout, notebook 10's platform searches against
## held-out checks, about 10 minutes)
bench: $(VENV)/.stamp
	$(PY) -m benchmarks.run $(PARTS)

## make mjcf: build/platform.xml, the MJCF of the paper's platform (python -m mujoco.viewer --mjcf=build/platform.xml)
mjcf: $(VENV)/.stamp
	$(PY) -m stewart.physics build/platform.xml

## make lab [PORT=8888]: JupyterLab on 127.0.0.1, token printed, repo-local settings (lab/overrides.json)
lab: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.lab --port $(or $(PORT),8888)

## make lock: regenerate environment.lock from pyproject.toml (uv, with hashes)
lock:
	$(PYTHON_BOOT) -m venv build/lock-tools
	build/lock-tools/bin/python -m pip install --quiet uv==0.13.8
	# uv keeps the versions already in its output file where they still fit: start from the lock
	cp environment.lock build/environment.lock.body
	build/lock-tools/bin/python -m uv pip compile pyproject.toml requirements-build.in -c lock-constraints.txt --all-extras --quiet \
	    --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
	    --generate-hashes --no-strip-extras --no-header -o build/environment.lock.body
	{ echo "# environment.lock: every package of the stewart environment, exact version and sha256."; \
	  echo "# Generated by 'make lock' from pyproject.toml with:"; \
	  echo "#   uv pip compile pyproject.toml requirements-build.in -c lock-constraints.txt --all-extras --python-version 3.11 --python-platform x86_64-unknown-linux-gnu --generate-hashes --no-strip-extras"; \
	  echo "# Installed by 'make' with: pip install --require-hashes -r environment.lock; pip install --no-deps -e ."; \
	  cat build/environment.lock.body; } > environment.lock

## make strip: clear figure outputs and metadata, keep the NBVAL_CHECK_OUTPUT number cells
strip: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.pipeline strip $(wildcard notebooks/*.ipynb)

## make clean: every generated output and every compiled cache (Numba's __pycache__ included)
clean:
	rm -rf build figures/*.png figures/*.pdf results/*.json results/summary.md results/INCOMPLETE
	find stewart tests benchmarks -name __pycache__ -type d -prune -exec rm -rf {} +

## make record: execute the source notebooks in place and strip them (records the checked numbers)
record: $(VENV)/.stamp
	$(PY) -m stewart.reproduction.pipeline record $(NOTEBOOKS)

## make test-browser: JupyterLab and the report in headless Chromium (Debian's chromium, chromium-driver);
## screenshots in build/screenshots/. test-lab: the notebooks and the explorer in Lab (LAB_JOBS workers);
## test-report: builds the report (make report; REPORT_FROM=build/nbval: from the notebooks nbval just ran)
## and opens every page.
test-browser: test-lab test-report

BROWSER_CHECK = if [ ! -x $(CHROMIUM) ] || [ ! -x $(CHROMEDRIVER) ]; then \
	    if [ "$$STEWART_REQUIRE_BROWSER" = 1 ]; then \
	        echo "browser tests required, but $(CHROMIUM) or $(CHROMEDRIVER) is missing"; exit 1; fi; \
	    echo "browser tests skipped: no chromium here (apt-get install chromium chromium-driver, then make test-browser)"; \
	    exit 0; fi

test-lab: $(VENV)/.stamp
	@$(BROWSER_CHECK); \
	$(PY) -m pytest tests/browser/test_lab_in_chromium.py -q -p no:cacheprovider --durations=12 -n $(or $(LAB_JOBS),2) && \
	$(PY) -c "import json; d = json.load(open('build/browser/latency.json')); print('explorer latency [s]: median', \
	    round(d['median_s'], 3), '(goal', d['goal_median_s'], 's:', d['goal'] + ')', 'all', [round(x, 3) for x in d['latencies_s']])"

test-report: $(VENV)/.stamp
	@$(BROWSER_CHECK); \
	$(PY) -m stewart.reproduction.report $(if $(REPORT_FROM),--from $(REPORT_FROM)) && \
	$(PY) -m pytest tests/browser/test_report_in_chromium.py -q -p no:cacheprovider
