# Every target installs what it needs into a local venv first (fresh machine: Python 3.11 + internet to PyPI).
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PRESET  ?= testbed
RUN_DIR ?= runs/$(PRESET)
SWEEP_ARGS ?= --mcap

.PHONY: install test train eval-sweep bench demo kinetix acnet-gap clean

$(STAMP): requirements.lock pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install -q --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

install: $(STAMP)

## The README's test command. Two workers, one test file each at a time (module fixtures stay whole): the
## Kinetix pipeline file (~9.5-15 min on 2 cores, collected first: tests/conftest.py) runs beside the rest.
test: install
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

## Base policy, Training-time RTC and ACNet with equal exposure (resumable; checkpoints in $(RUN_DIR)).
train: install
	$(BIN)/python -m acnet_jax.train --preset $(PRESET) --run-dir $(RUN_DIR)

## Every scheme x delay -> experiments/results/<benchmark>/{sweep.csv,table.md,*.png}.
eval-sweep: install
	$(BIN)/python -m acnet_jax.sweep --preset $(PRESET) --run-dir $(RUN_DIR) $(SWEEP_ARGS)

## Per-chunk latency, chunk rate, jerk and handoff per scheme -> experiments/results/bench/.
bench: install
	$(BIN)/python -m acnet_jax.bench --preset $(PRESET) --run-dir $(RUN_DIR)

## Kinetix (paper Table I): experts, data, policies, sweep; resumable (STAGE=experts|data|policies|sweep).
kinetix: install
	$(BIN)/python -m acnet_jax.kinetix --preset $(or $(KINETIX_PRESET),full) --run-dir runs/kinetix --stage $(or $(STAGE),all) $(KINETIX_ARGS)

## Diagnostic: naive and ACNet on the epoch-24 and epoch-32 bases, ACNet 8 vs 24 epochs (trains `make train` first).
acnet-gap: install
	$(BIN)/python experiments/acnet_gap.py --preset $(PRESET) --run-dir $(RUN_DIR)

## The main job on the embedded default: train, then sweep.
demo: train eval-sweep

clean:
	rm -rf $(VENV) runs
