# lmpc: set up, test, and run the trial loop generate -> fly -> learn -> generate.
#
#   make demo                 set up, then the paper's six-trial circle experiment (runs/circle)
#   make test                 set up, then the whole test suite (TEST_WORKERS=2 processes, then the
#                             real-time tests alone)
#   make trials CONFIG=configs/circle.yaml TRIALS=6 OUT=runs/circle
#   make bench                solver benchmark (figures, not pass/fail)
#
# The trial loop is incremental: re-running does nothing; editing CONFIG or a file it reads
# (its vehicle file, its trajectory CSV or HDF5 file) reruns what depends on it. Different OUT folders are
# independent, so they can run at the same time, each with make -j.

SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
LMPC := $(VENV)/bin/lmpc
STAMP := $(VENV)/.installed

CONFIG ?= configs/circle.yaml
TRIALS ?= 6
OUT ?= runs/circle
# The files CONFIG reads (lmpc_cli.stages.config_inputs: model.vehicle, a trajectory file),
# found when the loop runs (after the installation); a config it cannot read adds none (lmpc
# generate then names the problem).
CONFIG_DEPS ?= $(shell $(PY) -c 'import sys; from lmpc_cli.stages import config_inputs; \
  print(" ".join(config_inputs(sys.argv[1])))' $(CONFIG) 2>/dev/null)
LMPC_FLAGS ?= -q
# the plant of make trials' flights: sim, linear, udp://HOST:PORT or mavlink://HOST:PORT (a running
# lmpc sitl [--protocol mavlink], docs/px4.md); PLANT_FLAGS: lmpc fly's options for that plant, e.g.
# "--autopilot ardupilot" (docs/ardupilot.md), "--rt-priority 50", "--safe-mode hold"
PLANT ?= sim
PLANT_FLAGS ?=

.PHONY: all setup test demo trials report bench clean-runs mutants FORCE
all: test

setup: $(STAMP)

# One virtual environment, installed once; flock serializes concurrent makes.
$(STAMP): pyproject.toml
	@flock .venv.lock bash -c '\
	  set -e; \
	  if [ ! -x $(PY) ]; then $(PYTHON) -m venv $(VENV); fi; \
	  $(PY) -m pip install -q --upgrade pip >/dev/null; \
	  $(PY) -m pip install -q -e ".[test,compare,sweep,mavlink]"; \
	  touch $(STAMP)'

# make test: the suite in two parts, each failing on "no tests collected" (pytest's exit 5): the
# tests not marked realtime on TEST_WORKERS processes (pytest-xdist), then the real-time ones
# (marker realtime: real sockets and deadlines) alone, so that no other test loads the cores
# under them
TEST_WORKERS ?= 2
test: $(STAMP)
	@$(PY) -m pytest -p no:cacheprovider -n $(TEST_WORKERS) -m "not realtime"; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi; \
	  [ $$rc -eq 0 ] || exit $$rc; \
	  $(PY) -m pytest -p no:cacheprovider -m realtime; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "error: pytest collected no realtime tests" >&2; exit 1; fi; exit $$rc

demo: $(STAMP)
	$(MAKE) trials CONFIG=configs/circle.yaml TRIALS=6 OUT=runs/circle

bench: $(STAMP)
	$(LMPC) bench

# --- the trial loop -------------------------------------------------------------------------
TRIAL_IDS := $(shell seq 1 $(TRIALS))

trials: $(OUT)/summary.json $(OUT)/trial_1/plan_fig2.png

# A copy of the config and of the files it reads (CONFIG_DEPS) that changes only when their
# content does.
$(OUT)/config.yaml: FORCE | $(STAMP)
	@mkdir -p $(OUT)
	@deps="$(CONFIG_DEPS)"; cat $(CONFIG) $$deps > $@.tmp
	@if cmp -s $@.tmp $@; then rm -f $@.tmp; else mv $@.tmp $@; echo "config $(CONFIG) (or $(or $(CONFIG_DEPS),no file it reads)) changed: trials rerun"; fi

$(OUT)/trial_1/plan.h5: $(OUT)/config.yaml
	$(LMPC) generate $(CONFIG) -o $@ $(LMPC_FLAGS)

# flight.h5 only ever holds a completed flight of the plan beside it: an interrupted or
# aborted flight (Ctrl-C, SIGTERM, a safety abort) is written to flight.aborted.h5 and the
# target is removed, so the next run flies again; a kill leaves at most a temporary file.
# An aborted flight.h5 of an older lmpc is set aside as flight.aborted.h5 and flown again.
define TRIAL_RULES
$(OUT)/trial_$(1)/flight.h5: $(OUT)/trial_$(1)/plan.h5
	@rm -f $$@
	$(LMPC) fly $$< -o $$@ --aborted-out $(OUT)/trial_$(1)/flight.aborted.h5 --trial $(1) --plant $(PLANT) $(PLANT_FLAGS) $(LMPC_FLAGS)
endef

# lmpc learn, or: the flight is an aborted one (older lmpc) -> set it aside, fly again, learn.
# $(1) flight, $(2) output, $(3) prior option, $(4) trial
LEARN = $(LMPC) learn $(1) $(3) -o $(2) || { rc=$$$$?; \
	  if $(LMPC) info $(1) 2>/dev/null | grep -q '"status": "aborted"'; then \
	    mv -f $(1) $(dir $(1))flight.aborted.h5 && echo "$(1): aborted flight set aside as flight.aborted.h5; flying again" && \
	    $(LMPC) fly $(dir $(1))plan.h5 -o $(1) --aborted-out $(dir $(1))flight.aborted.h5 --trial $(4) --plant $(PLANT) $(PLANT_FLAGS) $(LMPC_FLAGS) && \
	    $(LMPC) learn $(1) $(3) -o $(2); else exit $$$$rc; fi; }

define LATER_TRIAL_RULES
$(OUT)/trial_$(1)/plan.h5: $(OUT)/trial_$(2)/learned.h5 $(OUT)/config.yaml
	$(LMPC) generate $(CONFIG) --disturbance $$< -o $$@ $(LMPC_FLAGS)
$(OUT)/trial_$(1)/learned.h5: $(OUT)/trial_$(1)/flight.h5 $(OUT)/trial_$(2)/learned.h5
	$(call LEARN,$(OUT)/trial_$(1)/flight.h5,$(OUT)/trial_$(1)/learned.h5,--prior $(OUT)/trial_$(2)/learned.h5,$(1))
endef

define FIRST_LEARN_RULE
$(OUT)/trial_1/learned.h5: $(OUT)/trial_1/flight.h5
	$(call LEARN,$(OUT)/trial_1/flight.h5,$(OUT)/trial_1/learned.h5,,1)
endef
$(eval $(FIRST_LEARN_RULE))

$(foreach k,$(TRIAL_IDS),$(eval $(call TRIAL_RULES,$(k))))
$(foreach k,$(wordlist 2,$(words $(TRIAL_IDS)),$(TRIAL_IDS)),$(eval $(call LATER_TRIAL_RULES,$(k),$(shell expr $(k) - 1))))

# Fig. 2 of the paper: trial 1's plan (plan_fig2.png, with plan_xy.png and plan_inputs.png).
$(OUT)/trial_1/plan_fig2.png: $(OUT)/trial_1/plan.h5
	$(LMPC) plot $< -o $(OUT)/trial_1 > /dev/null

$(OUT)/summary.json: $(foreach k,$(TRIAL_IDS),$(OUT)/trial_$(k)/flight.h5 $(OUT)/trial_$(k)/learned.h5)
	$(LMPC) report $(OUT) --trials $(TRIALS)

report: $(STAMP)
	$(LMPC) report $(OUT) --trials $(TRIALS)

clean-runs:
	rm -rf runs

# --- mutation testing (docs/testing.md) -----------------------------------------------------
# mutmut over the core modules ([tool.mutmut] in pyproject.toml), in a copy of the tree under
# build/mutation, ONE worker (the machine is shared), numba hidden so that the numpy kernel runs
# (numba cannot compile mutmut's trampolines). Prints the kill rate per module and overall.
# Narrower runs (the copy's [tool.mutmut] is rewritten, pyproject.toml is not):
#   MUTANTS='lmpc_cli.track.*'               only these mutant names (globs)
#   MUTATE='lmpc_cli/track.py'               only these files (space-separated)
#   MUTATION_TESTS='tests/test_a.py tests/test_b.py'   only these test files
MUTATION_DIR ?= build/mutation
MUTANTS ?=
MUTATE ?=
MUTATION_TESTS ?=
mutants: $(STAMP)
	@$(PY) -c 'import mutmut' 2>/dev/null || $(PY) -m pip install -q -e ".[mutation]"
	@rm -rf $(MUTATION_DIR) && mkdir -p $(MUTATION_DIR)/tree $(MUTATION_DIR)/nonumba/numba
	@git ls-files -co --exclude-standard | grep -v '^benchmarks/' | tar cf - -T - | tar xf - -C $(MUTATION_DIR)/tree
	@echo 'raise ImportError("numba hidden for mutation testing")' > $(MUTATION_DIR)/nonumba/numba/__init__.py
	@cd $(MUTATION_DIR)/tree && MUTATE='$(MUTATE)' MUTATION_TESTS='$(MUTATION_TESTS)' $(abspath $(PY)) -c 'import json, os, re; \
	  t = open("pyproject.toml").read(); \
	  m, s = os.environ["MUTATE"].split(), os.environ["MUTATION_TESTS"].split(); \
	  t = re.sub(r"only_mutate = \[.*?\]\n", "only_mutate = " + json.dumps(m) + "\n", t, flags=re.S) if m else t; \
	  t = re.sub(r"pytest_add_cli_args_test_selection = \[.*?\]\n", "pytest_add_cli_args_test_selection = " + json.dumps(s) + "\n", t, flags=re.S) if s else t; \
	  open("pyproject.toml", "w").write(t)'
	@echo "mutmut: one worker, log in $(MUTATION_DIR)/tree/mutmut.log"
	@cd $(MUTATION_DIR)/tree && start=$$(date +%s) && \
	  PYTHONPATH=$(abspath $(MUTATION_DIR))/nonumba $(abspath $(VENV))/bin/mutmut run --max-children 1 \
	    $(MUTANTS) > mutmut.log 2>&1; rc=$$?; \
	  echo "mutmut run: exit $$rc, wall time $$(( $$(date +%s) - start )) s"; \
	  $(abspath $(VENV))/bin/mutmut results --all true 2>/dev/null > results.txt; \
	  $(abspath $(PY)) -c 'import re, collections; \
	    c = collections.defaultdict(collections.Counter); \
	    pat = re.compile(r"\s*(lmpc_cli(?:\.\w+)*?)\.x[_\u01c1].*?: (.*)"); \
	    [c[m.group(1)].update([m.group(2).strip()]) for m in map(pat.match, open("results.txt")) if m]; \
	    c["all"] = sum(c.values(), collections.Counter()); \
	    run = lambda v: sum(v.values()) - v["not checked"] - v["no tests"]; \
	    print("%-28s %7s %7s %6s  %s" % ("module", "killed", "checked", "rate", "others (not in the rate: not checked, no tests)")); \
	    [print("%-28s %7d %7d %5.1f%%  %s" % (k, v["killed"], run(v), 100.0 * v["killed"] / max(run(v), 1), \
	      dict(x for x in v.items() if x[0] != "killed"))) for k, v in c.items() if sum(v.values())]'

FORCE:
