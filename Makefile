# The two commands of the README: `make run` and `make test`. Both set everything up first (idempotent).
.PHONY: setup run test bench clean-deps

setup:
	@bash scripts/bootstrap.sh

run: setup
	.venv/bin/afford-studio serve

test: setup
	.venv/bin/python -m pytest -q tests

bench: setup
	.venv/bin/python bench/run_all.py

clean-deps:
	rm -rf .venv .deps
