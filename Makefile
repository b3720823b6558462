# cbha: every target sets up first (scripts/setup.sh is idempotent), so each works on a fresh machine.
SHELL := /bin/bash
ENV := set +u; source ./env.sh; set -u;

.PHONY: setup run test bench lint clean

setup:
	@bash scripts/setup.sh

## run: the main job: the simulated closed loop (trajectory -> ik -> driver -> fk), recorded to bags/, validated
run: setup
	@$(ENV) cbha run --validate

## test: the whole test suite (pytest) and ruff
test: setup
	@$(ENV) ruff check cbha_kinematics test bench scripts launch && python -m pytest

## bench: speed and accuracy figures (printed, not asserted); BENCH=name runs only matching scripts
bench: setup
	@$(ENV) python bench/run_all.py $(BENCH)

lint: setup
	@$(ENV) ruff check cbha_kinematics test bench scripts launch

clean:
	rm -rf build install log .stamps env.sh
