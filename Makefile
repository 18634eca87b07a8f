# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create (or reuse) the virtualenv in .venv and install the pinned versions.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Stay on loopback; find the wheels' ament index. No ROS_DOMAIN_ID: `make demo` picks a free
# domain (and says which), the tests give each graph one of their own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
export AMENT_PREFIX_PATH := $(abspath $(VENV)):$(AMENT_PREFIX_PATH)
export PATH := $(abspath $(VENV))/bin:$(PATH)

.PHONY: demo test test-fast test-stock lint typecheck bench bench-graph faults two-hosts report params-doc docs-test venv clean

venv: $(STAMP)

# The kernels too: an edited one is compiled into the cache here, not by the next node start.
$(STAMP): requirements.txt requirements-dev.txt setup.py package.xml \
		kinova_torque_ctrl/control/tick_kernels.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	$(VENV)/bin/ktc warmup
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ktc demo

lint: $(STAMP)
	$(VENV)/bin/ruff check kinova_torque_ctrl test benchmarks launch

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# The tiers (test/conftest.py; docs/tests.md). test-fast: every test that starts no process
# and joins no DDS domain, on both cores (the edit-run loop, ~1.5 min). test: that, then every
# graph test but the long ones, one at a time (their timing is what they check), then two
# graph tests once more on rclpy's stock SingleThreadedExecutor (the comparison path must keep
# working: a lockstep ET run against the headless one, run-time parameters); `make
# test-stock` runs every graph test on it. The long runs have targets of their own below.
PYTEST := $(PY) -m pytest -q
FAST := not graph and not long

test-fast: $(STAMP)
	$(PYTEST) -n 2 --dist loadfile -m "$(FAST)" --durations=10

test: lint typecheck
	$(PYTEST) -n 2 --dist loadfile -m "$(FAST)" --durations=10
	$(PYTEST) -m "graph and not long" --durations=25
	KTC_EXECUTOR=single KTC_LOCKSTEP_COMPENSATORS=ET $(PYTEST) -m "graph and not long" \
		test/graph/test_graph_lockstep.py test/graph/test_graph_params.py

test-stock: $(STAMP)
	KTC_EXECUTOR=single $(PYTEST) -m "graph and not long" test/graph/test_graph_*.py

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

bench-graph: $(STAMP)
	$(PY) benchmarks/bench_graph.py

# The long fault runs (`make test` has one of each mechanism): 20 kills of the inner loop in
# one real-time graph; every test marked `long` of these files: every node killed, stopped
# and restarted in a real-time and a lockstep graph and a second graph in the same domain
# (the fault matrix with -s), the short fault sequence, the paper's experiment through the
# Kortex path for PF and ET, a namesake past its grace, an intruding bridge and a replay 20
# times each with both cores busy, three rounds of bringup's stop signals, the watchdog
# test; the property-based tests with many more examples (the compiled tick against the
# numpy one too, and on the protocol from every loop); and 5 minutes of the soak.
faults: $(STAMP)
	KTC_CRASH_KILLS=20 $(PYTEST) -s test/graph/test_graph_crash.py
	$(PYTEST) -s -rxX -m long test/graph/test_faults.py test/kortex/test_kortex_experiment.py \
		test/graph/test_graph_integrity.py test/graph/test_bringup_signals.py \
		test/graph/test_graph_watchdog.py
	KTC_FUZZ_EXAMPLES=1000 $(PYTEST) test/bag/test_bag_fuzz.py
	KTC_TICK_EXAMPLES=600 $(PYTEST) -m "long or not long" test/control/test_tick_compiled.py
	KTC_HOSTILE_EXAMPLES=300 $(PYTEST) test/graph/test_hostile_params.py \
		test/config/test_hostile_config.py
	KTC_SOAK_S=300 $(PY) benchmarks/soak.py build/soak-faults --overwrite

# The graph across two hosts (two network namespaces, as root; skipped with the reason where
# refused): the delay sweep, 0 / 0.5 / 1 / 2 ms each way, lockstep and real time, and one host;
# prints the table of docs/realtime.md, "Bridge and controllers on two hosts" (KTC_TWO_HOSTS_JSON=FILE
# also writes it as JSON). `make test` runs the short version.
two-hosts: $(STAMP)
	KTC_TWO_HOSTS_SWEEP=1 $(PYTEST) -s -rs test/graph/test_two_hosts.py

# The paper's sweep and its page, from scratch: the five runs (config/studies/paper.yaml) in
# parallel into a fresh build/report, then build/report/report.md with its figures; then each
# study beyond the paper (issue 14) into build/<study>, its page with the figures named
# after the colon. ~30 min on two cores.
STUDIES := constant_disturbance:path,error,energy step_disturbance:path,error,residual,energy \
	high_speed:path,error,energy large_error:error,torque,energy model_error:error \
	rotor_inertia:error delay_noise:error robustness:error paper_like:path,error,torque,residual \
	wall_contact:path,error,torque,energy push:error,torque,energy \
	disturbance_spectrum:error,residual
report: $(STAMP)
	rm -rf build/report $(foreach s,$(STUDIES),build/$(firstword $(subst :, ,$(s))))
	$(VENV)/bin/ktc sweep config/studies/paper.yaml --out build/report
	$(VENV)/bin/ktc report build/report
	set -e; for s in $(STUDIES); do name=$${s%%:*}; \
		$(VENV)/bin/ktc sweep config/studies/$$name.yaml --out build/$$name --quiet; \
		$(VENV)/bin/ktc report build/$$name --figures $${s#*:}; done

# The docs' shell blocks (test/package/test_docs_run.py), each in a copy of the repository:
# those marked `run` (`make test` runs them too) and `long` (minutes in all); -m "": every tier.
docs-test: $(STAMP)
	$(PYTEST) -s -m "" test/package/test_docs_run.py

# docs/parameters.md, every node's parameters from the config classes (apps/param_reference.py;
# test/config/test_param_reference.py fails when the committed page differs).
params-doc: $(STAMP)
	$(VENV)/bin/ktc param reference --output docs/parameters.md

clean:
	rm -rf $(VENV) build install log *.egg-info

# The soak (docs/soak.md): the real-time graph with the recorder for an hour (KTC_SOAK_S=600
# for ten minutes), every node's RSS and the bridge's missed deadlines every 10 s into
# $(SOAK_DIR)/soak.csv and soak.png; fails on a node growing > 5 MB after the first minute or
# missed deadlines trending up. `make faults` runs 5 minutes of it.
SOAK_DIR ?= build/soak
.PHONY: soak
soak: $(STAMP)
	$(PY) benchmarks/soak.py $(SOAK_DIR) --overwrite
