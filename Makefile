# The two commands of the README: `make run` and `make test`. Both set everything up first (idempotent).
.PHONY: setup run test test-fast bench clean-deps

setup:
	@bash scripts/bootstrap.sh

run: setup
	.venv/bin/afford-studio serve

test: setup
	.venv/bin/python -m pytest -q tests

# The edit loop's tier: no slow, rendering or browser tests (~55 s of test time on 2 quiet cores, ~1/6 of the
# suite; several minutes when other jobs share the cores). `make test` stays the whole suite (what CI runs).
test-fast: setup
	.venv/bin/python -m pytest -q -m "not slow and not render and not browser" tests

bench: setup
	.venv/bin/python bench/run_all.py

clean-deps:
	rm -rf .venv .deps
