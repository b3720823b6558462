# cbha: every target sets up first (scripts/setup.sh is idempotent), so each works on a fresh machine.
SHELL := /bin/bash
ENV := set +u; source ./env.sh; set -u;

.PHONY: setup run test bench lint clean

setup:
	@bash scripts/setup.sh

## run: the main job: the simulated closed loop (trajectory -> ik -> driver -> fk), recorded to bags/, validated
run: setup
	@$(ENV) cbha run --validate

## test: ruff, mypy on the core (mypy.ini), then the whole test suite (pytest)
test: setup
	@$(ENV) ruff check cbha_kinematics test bench scripts launch && mypy && python -m pytest

## bench: speed and accuracy figures (printed, not asserted); BENCH=name runs only matching scripts
bench: setup
	@$(ENV) python bench/run_all.py $(BENCH)

## lint: ruff, and mypy on the core (every module but nodes/ and cli/; mypy.ini)
lint: setup
	@$(ENV) ruff check cbha_kinematics test bench scripts launch && mypy

clean:
	rm -rf build install log .stamps env.sh
