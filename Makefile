# The two commands a newcomer needs are `make demo` and `make test` (see README.md).
.PHONY: setup demo test bench init-checkpoint results lock

setup:
	bash scripts/setup.sh

demo: setup
	bash scripts/demo.sh $(ARGS)

test: setup
	bash scripts/run_tests.sh

bench: setup
	bash -c '. scripts/env.sh && for b in bench/bench_*.py; do echo "== $$b"; python "$$b" || exit 1; done'

# The checkpoint the demo starts from (models/cpu-small/), trained offline on synthetic training scenes.
init-checkpoint: setup
	bash scripts/make_init_checkpoint.sh

# The results page (docs/results.md): the paper's ablation on held-out synthetic scenes.
results: setup
	bash scripts/make_results.sh

# Re-pin requirements.lock from the venv (after adding or upgrading a dependency).
lock:
	.venv/bin/python scripts/freeze_lock.py
