# smog: the two commands users need are 'make demo' (the mission) and 'make test'.
SHELL := /bin/bash
.DEFAULT_GOAL := help
ENV := source setup.bash &&

.PHONY: help setup demo mission train test lock clean params bench-blue bench-train bench-plan bench-ros bench-online bench-scale

help:
	@echo "make demo   - fly the 3-drone mission over ROS 2, write out/demo/ (DEMO_ARGS=...)"
	@echo "make mission ARGS=\"n_drones:=3 mode:=random\" - the launch file, name:=value arguments"
	@echo "make train ARGS=\"--preset quick --out runs/quick\" - the offline C51 trainer"
	@echo "make test   - set up if needed, then the linter and every test"
	@echo "make setup  - venv with pinned dependencies, mended ROS wheels, built workspace"
	@echo "make lock   - re-resolve requirements.in into requirements.lock"
	@echo "make params - regenerate node configs and docs/nodes.md parameter tables from the code"
	@echo "make bench-blue / bench-train / bench-plan / bench-ros / bench-online / bench-scale - benchmarks (QUICK=1 for the CI-sized run)"

setup:
	@bash tools/setup.sh

demo: setup
	@$(ENV) python -m smog_bringup.demo $(DEMO_ARGS)

# The launch file with its name:=value arguments (ros2 launch smog_bringup mission.launch.yaml).
mission: setup
	@$(ENV) python -m smog_bringup.launch_main $(ARGS)

train: setup
	@$(ENV) python -m smog_planner.learning.train_cli $(ARGS)

test: setup
	@$(ENV) bash tools/run_tests.sh

# The node configs and docs/nodes.md's parameter tables, from the nodes' parameter classes.
params: setup
	@$(ENV) python tools/gen_params.py --write

lock:
	@bash tools/lock.sh

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log

# Benchmarks print tables with their reference measured in the same run; QUICK=1 shrinks them.
BENCH_FLAGS := $(if $(QUICK),--quick,)

bench-blue: setup
	@$(ENV) nice python smog_assimilator/benchmarks/bench_blue.py $(BENCH_FLAGS)

bench-train: setup
	@$(ENV) nice python smog_planner/benchmarks/bench_train.py $(BENCH_FLAGS)

bench-plan: setup
	@$(ENV) nice python smog_planner/benchmarks/bench_plan.py $(BENCH_FLAGS)

bench-ros: setup
	@$(ENV) nice python smog_bringup/benchmarks/bench_ros.py $(BENCH_FLAGS)

bench-online: setup
	@$(ENV) nice python smog_bringup/benchmarks/bench_online.py $(BENCH_FLAGS)

# Field scale: missions over ROS and in-process, then BLUE per slot (n = 1e4, ~1e3 readings).
bench-scale: setup
	@$(ENV) nice python smog_bringup/benchmarks/bench_scale.py $(BENCH_FLAGS)
	@$(ENV) nice python smog_assimilator/benchmarks/bench_blue.py --slot $(BENCH_FLAGS)
