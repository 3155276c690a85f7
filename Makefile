# Two commands: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
# Every process that may start ROS runs under the safety wrapper (LOCALHOST discovery,
# per-run domain id, temp log dir): mirror_pose_ros/ros/env.py is the one place it is set.
ROS_SAFE := $(PY) -m mirror_pose_ros.ros.env --
export ANNY_CACHE_DIR ?= $(abspath $(VENV))/anny_cache

.PHONY: all demo test lint bench model clean-venv

all: test

$(STAMP): requirements.txt requirements-dev.txt requirements-build.txt requirements-nodeps.txt \
		requirements-ros-build.txt setup.py pyproject.toml tools/build_interfaces.sh \
		$(wildcard ros_interfaces/*/*.* ros_interfaces/*/msg/*.msg)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# torch first and alone: the CPU build on local disk (any other spec pulls CUDA).
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -r requirements.txt -r requirements-dev.txt
	$(PIP) install -q --no-deps -r requirements-build.txt
	$(PIP) install -q --no-deps -r requirements-nodeps.txt
	$(PIP) install -q --no-deps -e .
	# tf2_msgs (no Kilted wheel) generated and compiled into the venv: pose_fitting's /tf
	$(PIP) install -q -r requirements-ros-build.txt
	tools/build_interfaces.sh $(VENV)
	# the fitter's compiled loops, compiled once here (numba's disk cache), not in a test
	$(PY) -m mirror_pose_ros.fitting.views_kernel
	touch $@

demo: $(STAMP)
	$(ROS_SAFE) $(VENV)/bin/mirror-pose model-info
	$(ROS_SAFE) $(VENV)/bin/mirror-pose demo

lint: $(STAMP)
	$(VENV)/bin/ruff check mirror_pose_ros test tools launch setup.py

test: $(STAMP) lint
	$(ROS_SAFE) $(PY) -m pytest -q test

bench: $(STAMP)
	$(ROS_SAFE) $(PY) tools/bench_body_model.py

model: $(STAMP)
	$(PY) tools/build_embedded_model.py --out mirror_pose_ros/body/data/anny_smpl.npz

clean-venv:
	rm -rf $(VENV)
