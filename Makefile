# The two commands a newcomer needs are `make demo` and `make test` (see README.md).
.PHONY: setup demo test bench

setup:
	bash scripts/setup.sh

demo: setup
	bash scripts/demo.sh

test: setup
	bash scripts/run_tests.sh

bench: setup
	bash -c '. scripts/env.sh && for b in bench/bench_*.py; do echo "== $$b"; python "$$b" || exit 1; done'
