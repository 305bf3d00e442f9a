# rfgun_ros developer entry points.  `make run` and `make test` set up .venv themselves.
SHELL  := /bin/bash
PYTHON ?= python3
VENV   ?= .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.stamp

# Environment for every recipe (a value given by the user wins).
AMENT_PREFIX_PATH ?= $(abspath $(VENV))
ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
ROS_LOG_DIR ?= $(abspath build/ros_log)
export AMENT_PREFIX_PATH ROS_AUTOMATIC_DISCOVERY_RANGE ROS_LOG_DIR

# An editable install (pip -e, PEP 660) does not install setup.py's data_files, so the ament
# index entry and share/rfgun_ros are made here, as symlinks into the source tree (edits of
# config/ and launch/ are seen at once, like `colcon build --symlink-install`).
SHARE  := $(VENV)/share/rfgun_ros
INDEX  := $(VENV)/share/ament_index/resource_index/packages

.PHONY: venv run test bench clean distclean

venv: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml requirements-ros.txt requirements-dev.txt Makefile
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip
	$(VPY) -m pip install -r requirements-ros.txt -r requirements-dev.txt -e .
	mkdir -p $(INDEX) $(SHARE)
	cp resource/rfgun_ros $(INDEX)/rfgun_ros
	for f in package.xml config launch; do \
	  rm -rf $(SHARE)/$$f && ln -s $(CURDIR)/$$f $(SHARE)/$$f; done
	touch $@

run: venv
	$(VENV)/bin/rfgun sim

# Two pytest-xdist workers (CI has 2 cores). Every test file is one work unit, and the files whose
# checks depend on wall-clock timing run one after the other on one worker (test/conftest.py);
# the order of the units is the collection's (that group first). PYTEST_WORKERS=0: one process.
PYTEST_WORKERS ?= 2
test: venv
	$(VPY) -m pytest test -q -n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder

bench: venv
	@set -e; shopt -s nullglob; files=(bench/*.py); \
	if [ $${#files[@]} -eq 0 ]; then echo "no benchmarks in bench/"; fi; \
	for f in "$${files[@]}"; do echo "== $$f"; $(VPY) "$$f"; done

clean:
	rm -rf build/ install/ log/ out/ .pytest_cache/ *.egg-info/
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
