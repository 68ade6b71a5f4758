# lmpc: set up, test, and run the trial loop generate -> fly -> learn -> generate.
#
#   make demo                 set up, then the paper's six-trial circle experiment (runs/circle)
#   make test                 set up, then the whole test suite
#   make trials CONFIG=configs/circle.yaml TRIALS=6 OUT=runs/circle
#   make bench                solver benchmark (figures, not pass/fail)
#
# The trial loop is incremental: re-running does nothing; editing CONFIG (or the
# vehicle file next to it) reruns what depends on it. Different OUT folders are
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
CONFIG_DEPS ?= $(wildcard $(dir $(CONFIG))flying_platform.yaml)
LMPC_FLAGS ?= -q

.PHONY: all setup test demo trials report bench clean-runs FORCE
all: test

setup: $(STAMP)

# One virtual environment, installed once; flock serializes concurrent makes.
$(STAMP): pyproject.toml
	@flock .venv.lock bash -c '\
	  set -e; \
	  if [ ! -x $(PY) ]; then $(PYTHON) -m venv $(VENV); fi; \
	  $(PY) -m pip install -q --upgrade pip >/dev/null; \
	  $(PY) -m pip install -q -e ".[test,compare]"; \
	  touch $(STAMP)'

test: $(STAMP)
	@$(PY) -m pytest -p no:cacheprovider; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi; exit $$rc

demo: $(STAMP)
	$(MAKE) trials CONFIG=configs/circle.yaml TRIALS=6 OUT=runs/circle

bench: $(STAMP)
	$(LMPC) bench

# --- the trial loop -------------------------------------------------------------------------
TRIAL_IDS := $(shell seq 1 $(TRIALS))

trials: $(OUT)/summary.json

# A copy of the config (and the vehicle file) that changes only when their content does.
$(OUT)/config.yaml: FORCE | $(STAMP)
	@mkdir -p $(OUT)
	@cat $(CONFIG) $(CONFIG_DEPS) > $@.tmp
	@if cmp -s $@.tmp $@; then rm -f $@.tmp; else mv $@.tmp $@; echo "config $(CONFIG) changed: trials rerun"; fi

$(OUT)/trial_1/plan.h5: $(OUT)/config.yaml
	$(LMPC) generate $(CONFIG) -o $@ $(LMPC_FLAGS)

define TRIAL_RULES
$(OUT)/trial_$(1)/flight.h5: $(OUT)/trial_$(1)/plan.h5
	$(LMPC) fly $$< -o $$@ --trial $(1) $(LMPC_FLAGS)
endef

define LATER_TRIAL_RULES
$(OUT)/trial_$(1)/plan.h5: $(OUT)/trial_$(2)/learned.h5 $(OUT)/config.yaml
	$(LMPC) generate $(CONFIG) --disturbance $$< -o $$@ $(LMPC_FLAGS)
$(OUT)/trial_$(1)/learned.h5: $(OUT)/trial_$(1)/flight.h5 $(OUT)/trial_$(2)/learned.h5
	$(LMPC) learn $$< --prior $(OUT)/trial_$(2)/learned.h5 -o $$@
endef

$(OUT)/trial_1/learned.h5: $(OUT)/trial_1/flight.h5
	$(LMPC) learn $< -o $@

$(foreach k,$(TRIAL_IDS),$(eval $(call TRIAL_RULES,$(k))))
$(foreach k,$(wordlist 2,$(words $(TRIAL_IDS)),$(TRIAL_IDS)),$(eval $(call LATER_TRIAL_RULES,$(k),$(shell expr $(k) - 1))))

$(OUT)/summary.json: $(foreach k,$(TRIAL_IDS),$(OUT)/trial_$(k)/flight.h5 $(OUT)/trial_$(k)/learned.h5)
	$(LMPC) report $(OUT)

report: $(STAMP)
	$(LMPC) report $(OUT)

clean-runs:
	rm -rf runs

FORCE:
