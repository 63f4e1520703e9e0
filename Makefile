# smog: the two commands users need are 'make demo' (the mission) and 'make test'.
SHELL := /bin/bash
.DEFAULT_GOAL := help
ENV := source setup.bash &&

.PHONY: help setup test lock clean

help:
	@echo "make setup  - venv with pinned dependencies, mended ROS wheels, built workspace"
	@echo "make test   - set up if needed, then run every test"
	@echo "make lock   - re-resolve requirements.in into requirements.lock"

setup:
	@bash tools/setup.sh

test: setup
	@$(ENV) bash tools/run_tests.sh

lock:
	@bash tools/lock.sh

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
