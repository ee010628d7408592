# pandalab: build the book, run the tests, open the notebooks.
#
#   make book    execute the notebooks that changed, in parallel (jupyter-cache), and
#                write book/_build/html
#   make test    lint, unit tests + doctests, the numerical tests again under a second
#                OpenBLAS kernel, every notebook via nbmake, a warnings-as-errors build of
#                the book from those executed notebooks, that book in headless Chromium,
#                and the wheel in a new venv running one notebook per part
#   make lab     JupyterLab on the book's notebooks
#   make serve   serve book/_build/html on http://127.0.0.1:8000 (PORT=...)
#   make browser-test  check book/_build/html on disk and in headless Chromium
#   make portability   the numerical tests under another OpenBLAS kernel (KERNEL=...)
#   make venv    only create/update .venv (the others do it when needed)
#   make franka-sim  the protocol simulator's own venv, for tests/test_franka.py
#   make lock    regenerate requirements.txt in a fresh virtual environment
#   make clean   remove build outputs (keeps .venv and the npm download in .cache)
#   make distclean  also remove .venv and .cache
#
# Works from a fresh clone with python3.11, make and npm: the first target that
# needs it creates .venv from requirements.txt (the lock).

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help
MAKEFLAGS += --no-builtin-rules

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PORT ?= 8000
# pip warns once per package about find-links/index folders that lack it: noise.
PIP_NOISE := ^WARNING: Location 'file://.*' is ignored
# Parallel workers of the tests and of the book's notebooks: the machine's cores.
JOBS ?= $(shell nproc 2>/dev/null || echo 2)

# book/_config.yml says `execute_notebooks: cache`; `make book` first executes the
# notebooks the cache lacks, JOBS at a time (book/_tools/execute_parallel.py), so
# that the build only renders. `make book EXECUTE=force` re-executes every notebook
# (e.g. after a change in pandalab/ that the cache, which is keyed on the
# notebooks' code cells only, cannot see); EXECUTE=off builds without executing.
EXECUTE ?= cache

BOOK := book
BUILD := $(BOOK)/_build
# make test executes copies of the notebooks here (nbmake --overwrite), then
# builds the HTML from them with execution off: each notebook runs once.
# (Not under book/_build: nbmake skips every path that contains "_build".)
TEST_SRC := .cache/book-test
TEST_HTML := $(TEST_SRC)/_build/html
REAL_TIME_NOTEBOOK := integration/real-arm.ipynb

# MathJax 3 from the npm registry, served from the book itself (no CDN).
MATHJAX_VERSION := 3.2.2
MATHJAX_TGZ := .cache/npm/mathjax-$(MATHJAX_VERSION).tgz
MATHJAX_DIR := $(BOOK)/_extra/mathjax
MATHJAX := $(MATHJAX_DIR)/tex-chtml.js

NOTEBOOKS = $(shell find $(BOOK) -name '*.ipynb' -not -path '$(BUILD)/*' -not -path '*/.ipynb_checkpoints/*' | sort)

.PHONY: help venv .venv franka-sim book test lint unit portability notebooks book-test browser-test wheel-test lab serve lock clean distclean

help:
	@sed -n '3,17p' Makefile | sed 's/^# \{0,1\}//'

# ---------------------------------------------------------------- environment
venv .venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	  echo "error: $(PYTHON) is not Python 3.11 (the lock in requirements.txt is for 3.11);" \
	       "run e.g. 'make PYTHON=python3.11 ...'" >&2; exit 1; }
	@test -x $(BIN)/python || { echo "creating $(VENV)"; $(PYTHON) -m venv $(VENV); }
	$(BIN)/python -m pip install --quiet -r requirements.txt 2>&1 | { grep -v "$(PIP_NOISE)" || true; }
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e . 2>&1 | { grep -v "$(PIP_NOISE)" || true; }
	@touch $@

# ---------------------------------------------------------- protocol simulator
# tests/test_franka.py runs pandalab.franka (pylibfranka, in the lock) against
# franka-sim, a server of libfranka's protocol over a MuJoCo FR3; franky-sim brings
# the FR3's MuJoCo model, so nothing is downloaded at run time. franka-sim pins
# numpy 1.26, so the two get a venv of their own (pandalab.protocol_sim starts the
# server from it, on loopback). `make unit` needs it and names it to the test,
# which then fails, rather than skips, if it does not work.
FRANKA_SIM_VENV := .cache/franka-sim-venv
FRANKA_SIM_PINS := franka-sim==1.1.7 franky-sim==1.0.4
# The stamp names the pins: changing them rebuilds the venv.
FRANKA_SIM := $(FRANKA_SIM_VENV)/.installed-$(subst ==,-,$(word 1,$(FRANKA_SIM_PINS)))-$(subst ==,-,$(word 2,$(FRANKA_SIM_PINS)))
franka-sim: $(FRANKA_SIM)

$(FRANKA_SIM):
	@rm -rf $(FRANKA_SIM_VENV)
	$(PYTHON) -m venv $(FRANKA_SIM_VENV)
	$(FRANKA_SIM_VENV)/bin/python -m pip install --quiet $(FRANKA_SIM_PINS) 2>&1 | { grep -v "$(PIP_NOISE)" || true; }
	$(FRANKA_SIM_VENV)/bin/python -c 'import franka_sim, franky_sim, mujoco'
	@touch $@

# --------------------------------------------------------------------- MathJax
$(MATHJAX_TGZ):
	@command -v npm >/dev/null 2>&1 || { \
	  echo "error: npm not found. It is needed once, to fetch mathjax@$(MATHJAX_VERSION)" \
	       "so that the built book renders math without internet" \
	       "(Debian/Ubuntu: apt-get install npm; conda: conda install nodejs)." >&2; exit 1; }
	@mkdir -p $(@D)
	cd $(@D) && npm pack --silent mathjax@$(MATHJAX_VERSION) >/dev/null
	@test -s $@ || { echo "error: npm pack did not produce $@" >&2; exit 1; }

$(MATHJAX): $(MATHJAX_TGZ)
	@rm -rf $(MATHJAX_DIR) $(MATHJAX_DIR).tmp
	@mkdir -p $(MATHJAX_DIR).tmp
	tar -xzf $< -C $(MATHJAX_DIR).tmp package/es5
	@mv $(MATHJAX_DIR).tmp/package/es5 $(MATHJAX_DIR)
	@rm -rf $(MATHJAX_DIR).tmp
	@# Only tex-chtml.js is loaded (it pulls its parts from input/, output/, ui/, a11y/,
	@# sre/); the other combined bundles would add 15 MB to the site.
	@find $(MATHJAX_DIR) -maxdepth 1 -name '*.js' ! -name tex-chtml.js -delete
	@touch $@

# ------------------------------------------------------------------------ book
book: $(STAMP) $(MATHJAX) $(FRANKA_SIM)
	@mkdir -p $(BOOK)/_extra/replays
ifneq ($(filter cache force,$(EXECUTE)),)
	$(BIN)/python $(BOOK)/_tools/execute_parallel.py $(BUILD)/.jupyter_cache $(NOTEBOOKS) \
	  --jobs $(JOBS) $(if $(filter force,$(EXECUTE)),--force)
	$(BIN)/jupyter-book build $(BOOK)
else
	@mkdir -p $(BUILD)
	@# (This copy of the config lives in _build/: its local extension paths are made
	@# absolute, since Jupyter Book resolves them from the config file's folder.)
	$(BIN)/python -c 'import os, sys, yaml; c = yaml.safe_load(open(sys.argv[1])); \
	  c["execute"]["execute_notebooks"] = sys.argv[2]; ext = c["sphinx"].get("local_extensions") or {}; \
	  c["sphinx"]["local_extensions"] = {k: os.path.abspath(os.path.join(os.path.dirname(sys.argv[1]), v)) for k, v in ext.items()}; \
	  yaml.safe_dump(c, open(sys.argv[3], "w"), sort_keys=False)' \
	  $(BOOK)/_config.yml $(EXECUTE) $(BUILD)/_config.$(EXECUTE).yml
	$(BIN)/jupyter-book build $(BOOK) --config $(BUILD)/_config.$(EXECUTE).yml
endif
	@echo "book: open $(BUILD)/html/index.html, or run 'make serve'"

# ------------------------------------------------------------------------ test
test: lint unit portability notebooks book-test wheel-test
	@echo "make test: all checks passed"

lint: $(STAMP)
	$(BIN)/ruff check .
	@if [ -n "$(NOTEBOOKS)" ]; then \
	  $(BIN)/nbstripout --verify --keep-id $(NOTEBOOKS) || { \
	    echo "error: notebooks must be stored without outputs: run" \
	         "'$(BIN)/nbstripout --keep-id <notebook>'" >&2; exit 1; }; \
	fi

unit: $(STAMP) $(FRANKA_SIM)
	PANDALAB_FRANKA_SIM_PYTHON=$(abspath $(FRANKA_SIM_VENV))/bin/python \
	  $(BIN)/pytest -n $(JOBS) --dist loadgroup

# The numerical tests and the library's doctests once more, under an OpenBLAS
# kernel that is not this CPU's default and with numpy's AVX2 loops off: other
# CPUs pick other kernels, and a float that differs in its last bit must not
# flip a test. KERNEL=auto takes Prescott (SSE3), or Nehalem where Prescott is
# the default; KERNEL=Haswell etc. picks one (only kernels this CPU can run).
# The pass checks that OpenBLAS really switched before it runs the tests.
KERNEL ?= auto
# Not test_task, test_hardening or test_pretrained: whole pick and places and
# model grading, minutes each. `make portability NUMERICAL_TESTS=tests` runs all.
NUMERICAL_TESTS := $(addprefix tests/test_,$(addsuffix .py,robot kinematics dynamics sim \
  symbolic symbolic_lyapunov learning_data learning_least_squares learning_networks \
  learning_experiments perception estimation joint_ekf planning trajectory control))
OPENBLAS_CORE = $(BIN)/python -c 'import numpy as np; np.ones((2, 2)) @ np.ones((2, 2))' 2>&1 \
  | sed -n 's/^Core: //p'
portability: $(STAMP)
	@if [ "$$(uname -m)" != x86_64 ]; then \
	  echo "portability: the OpenBLAS kernels named here are x86-64's; on $$(uname -m)" \
	       "run e.g. 'make portability KERNEL=<one of your OpenBLAS cores>'" >&2; \
	  [ "$(KERNEL)" != auto ] || exit 1; fi
	@default=$$(OPENBLAS_VERBOSE=2 $(OPENBLAS_CORE)); kernel=$(KERNEL); \
	if [ "$$kernel" = auto ]; then \
	  case "$$default" in Katmai|Prescott|Core2) kernel=Nehalem;; *) kernel=Prescott;; esac; fi; \
	used=$$(OPENBLAS_VERBOSE=2 OPENBLAS_CORETYPE=$$kernel $(OPENBLAS_CORE)); \
	if [ -z "$$used" ] || [ "$$used" = "$$default" ]; then \
	  echo "error: OPENBLAS_CORETYPE=$$kernel ran OpenBLAS kernel '$$used', the default" \
	       "'$$default': pick another with KERNEL=..." >&2; exit 1; fi; \
	echo "portability: OpenBLAS kernel $$used (default here: $$default), numpy without X86_V3 (AVX2)"; \
	OPENBLAS_CORETYPE=$$kernel NPY_DISABLE_CPU_FEATURES=X86_V3 ATEN_CPU_CAPABILITY=default \
	  $(BIN)/pytest -n $(JOBS) -p no:cacheprovider -q $(NUMERICAL_TESTS) pandalab

# Executes copies of the notebooks, so the sources stay without outputs; the
# copies keep the book's layout, so relative paths (../_extra/replays) work.
notebooks: $(STAMP) $(MATHJAX) $(FRANKA_SIM)
	@rm -rf $(TEST_SRC)
	@mkdir -p $(TEST_SRC)
	tar -C $(BOOK) --exclude=./_build --exclude='./_extra/replays/*' --exclude='.ipynb_checkpoints' -cf - . | tar -C $(TEST_SRC) -xf -
	@mkdir -p $(TEST_SRC)/_extra/replays
	$(BIN)/pytest --nbmake --overwrite --nbmake-timeout=600 -n $(JOBS) -p no:cacheprovider \
	  --ignore=$(TEST_SRC)/$(REAL_TIME_NOTEBOOK) $(TEST_SRC)
	@# Its FR3 protocol simulator runs libfranka's 1 kHz loop over UDP: the tracking figures
	@# the page compares shifted when another notebook shared the cores (CI), so it runs alone.
	$(BIN)/pytest --nbmake --overwrite --nbmake-timeout=600 -p no:cacheprovider \
	  $(TEST_SRC)/$(REAL_TIME_NOTEBOOK)

# Builds the HTML from the notebooks that `notebooks` executed, with execution
# off, failing on any warning (a notebook error already failed `notebooks`).
book-test: notebooks
	@# (The copy in $(TEST_SRC) has no ../benchmarks: the appendix reads the results here.)
	$(BIN)/python -c 'import os, sys, yaml; p = sys.argv[1]; c = yaml.safe_load(open(p)); \
	  c["execute"]["execute_notebooks"] = "off"; \
	  c["sphinx"]["config"]["pandalab_benchmark_results"] = os.path.abspath(sys.argv[2]); \
	  yaml.safe_dump(c, open(p, "w"), sort_keys=False)' \
	  $(TEST_SRC)/_config.yml benchmarks/results
	$(BIN)/jupyter-book build $(TEST_SRC) -W --keep-going
	@if grep -rlE '<script[^>]*src="https?://[^"]*mathjax' $(TEST_HTML) --include='*.html'; then \
	  echo "error: a page loads MathJax from the internet" >&2; exit 1; fi
	@grep -q 'mathjax/tex-chtml.js' $(TEST_HTML)/intro.html || { \
	  echo "error: intro.html does not load the local MathJax" >&2; exit 1; }
	@test -f $(TEST_HTML)/mathjax/tex-chtml.js
	@echo "book-test: $(TEST_HTML)/index.html"
	$(MAKE) --no-print-directory browser-test HTML=$(TEST_HTML)

# The built site on disk (no CDN reference, links resolve, launch and download
# buttons) and in headless Chromium (math typeset, meshcat replays drew with
# WebGL, no console error, nothing fetched from outside): tests/test_browser.py,
# which skips in a plain pytest run and runs for real here. Screenshots go to
# $(HTML)/_screenshots/. `make browser-test` alone checks book/_build/html.
HTML ?= $(BUILD)/html
browser-test: $(STAMP)
	@test -f $(HTML)/index.html || { echo "error: no book in $(HTML): run 'make book'" >&2; exit 1; }
	PANDALAB_HTML=$(HTML) $(BIN)/pytest -p no:cacheprovider -o addopts= -q tests/test_browser.py
	@echo "browser-test: screenshots in $(HTML)/_screenshots"

# The package as users get it: build the wheel, install it into a new venv and
# run one notebook per part (WHEEL_NOTEBOOKS) against it, from a folder outside
# the work tree, so that `import pandalab` can only find the wheel (a probe
# notebook checks where pandalab and its data files come from). Installing the
# lock into a fresh venv took 3 minutes here, so the new venv reuses .venv's
# third-party packages through a .pth file; the wheel goes in before that file
# exists, so that pip never sees, let alone uninstalls, .venv's editable pandalab.
# The .pth adds .venv's site-packages as a site directory, so that its own .pth
# files run too (Pinocchio's cmeel wheels put their modules on the path that way);
# the probe below checks that pandalab still comes from the wheel.
WHEEL_NOTEBOOKS ?= modeling/panda-in-pybullet perception-planning/kinematics-and-ik control/lyapunov-design
define WHEEL_PROBE
import pathlib, sys
import pandalab
from importlib.resources import files
here = pathlib.Path(pandalab.__file__).resolve()
venv = pathlib.Path(sys.prefix).resolve()
assert here.is_relative_to(venv), f"pandalab from {here}, not from the venv {venv}"
data = sorted(p.name for p in files("pandalab").joinpath("data").iterdir())
assert "panda_inertial_gaz2019.csv" in data, f"pandalab/data in the wheel: {data}"
from pandalab import provenance
commit = provenance.git_commit()
assert commit == provenance.NOT_A_CHECKOUT, f"an installed wheel reports commit {commit!r}"
print(f"pandalab from {here.parent}; data: {data}; provenance: {commit}")
endef
export WHEEL_PROBE
wheel-test: $(STAMP)
	@start=$$(date +%s); tmp=$$(mktemp -d -t pandalab-wheel-XXXXXX); \
	echo "wheel-test in $$tmp"; \
	mkdir -p $$tmp/src $$tmp/book/_extra/replays; \
	tar -cf - --exclude=__pycache__ pandalab pyproject.toml README.md | tar -C $$tmp/src -xf -; \
	$(BIN)/python -m pip wheel --quiet --no-deps --no-build-isolation --no-index -w $$tmp/dist $$tmp/src; \
	wheel=$$(ls $$tmp/dist/pandalab-*.whl); \
	$(BIN)/python -m venv --without-pip $$tmp/venv; \
	$(BIN)/python -m pip --python $$tmp/venv/bin/python install --quiet --no-deps --no-index $$wheel; \
	$(BIN)/python -c 'import sysconfig; print("import site; site.addsitedir(%r)" % sysconfig.get_path("purelib"))' \
	  > $$($$tmp/venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')/_pandalab_deps.pth; \
	$$tmp/venv/bin/python -c 'import os, sys, nbformat as f; nb = f.v4.new_notebook(); \
	  nb.cells = [f.v4.new_markdown_cell("# Wheel probe"), f.v4.new_code_cell(os.environ["WHEEL_PROBE"])]; \
	  nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}; \
	  f.write(nb, sys.argv[1])' $$tmp/book/wheel-probe.ipynb; \
	for nb in $(WHEEL_NOTEBOOKS); do \
	  mkdir -p $$tmp/book/$$(dirname $$nb); cp $(BOOK)/$$nb.ipynb $$tmp/book/$$nb.ipynb; done; \
	echo "wheel-test: $$(basename $$wheel) ($$(du -k $$wheel | cut -f1) kB), built and installed in $$(( $$(date +%s) - start )) s"; \
	(cd $$tmp/book && $$tmp/venv/bin/python -m pytest --nbmake --nbmake-timeout=600 -n $(JOBS) \
	  -p no:cacheprovider -q wheel-probe.ipynb $(addsuffix .ipynb,$(WHEEL_NOTEBOOKS))); \
	rm -rf $$tmp; \
	echo "wheel-test: passed in $$(( $$(date +%s) - start )) s"

# ----------------------------------------------------------------- utilities
# Jupyter refuses to run as root unless told; containers often are root.
LAB_FLAGS ?= $(if $(filter 0,$(shell id -u)),--allow-root)
lab: $(STAMP)
	$(BIN)/jupyter lab $(LAB_FLAGS) $(BOOK)

serve:
	@test -f $(BUILD)/html/index.html || { echo "error: no book yet: run 'make book'" >&2; exit 1; }
	@echo "serving $(BUILD)/html on http://127.0.0.1:$(PORT) (Ctrl-C stops)"
	$(PYTHON) -m http.server --bind 127.0.0.1 --directory $(BUILD)/html $(PORT)

# Regenerates the lock in a fresh virtual environment holding only pandalab and
# its extras, so that whatever else is installed in .venv (the benchmarks' peers
# in benchmarks/requirements-peers.txt) stays out of it. torch is installed
# first, pinned, so that pip takes the CPU wheel; its local label (+cpu) is
# dropped: the pin torch==2.13.0 matches the CPU wheel where one is available.
LOCK_VENV := .cache/lock-venv
lock:
	rm -rf $(LOCK_VENV)
	$(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install --quiet torch==2.13.0 2>&1 | { grep -v "$(PIP_NOISE)" || true; }
	$(LOCK_VENV)/bin/python -m pip install --quiet ".[book,test,franka]" 2>&1 | { grep -v "$(PIP_NOISE)" || true; }
	@{ \
	  echo "# pandalab lock: every package of the development environment, pinned."; \
	  echo "# Generated by 'make lock' in a fresh venv from 'pip freeze --all'"; \
	  echo "# (without pip and pandalab; torch's local label +cpu dropped). Python 3.11."; \
	  echo "# Direct dependencies and their ranges live in pyproject.toml; environment.yml"; \
	  echo "# repeats them at these versions (tests/test_packaging.py checks all three)."; \
	  $(LOCK_VENV)/bin/python -m pip freeze --all \
	    | grep -viE '^(pip|pandalab)( @|==)' \
	    | sed -E 's/^(torch==[^+]+)\+cpu$$/\1/'; \
	} > requirements.txt.tmp
	@mv requirements.txt.tmp requirements.txt
	@rm -rf $(LOCK_VENV)
	@echo "wrote requirements.txt ($$(grep -c '==' requirements.txt) pins)"

clean:
	rm -rf $(BUILD) $(TEST_SRC) $(MATHJAX_DIR) .pytest_cache .ruff_cache
	find $(BOOK)/_extra/replays -mindepth 1 -not -name .gitkeep -delete 2>/dev/null || true
	find . -name __pycache__ -type d -not -path './$(VENV)/*' -prune -exec rm -rf {} +

distclean: clean
	rm -rf .venv .cache  # never $(VENV): it may point at a conda environment
