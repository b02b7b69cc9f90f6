# Two entry points: `make demo` (the main job, end to end) and `make test` (the whole suite).
# Both create or reuse .venv with the pinned set from requirements.lock.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SHARED_DATA := ../shared/data/marine-debris-turntable
DATA_LINK := data/marine-debris-turntable

.PHONY: setup test demo data-link system-packages clean

# Worker processes of `make test` (pytest-xdist, one test file per worker at a time, so a file's
# module fixtures are built once) and of `make demo` (its policies and evaluation episodes; the
# same results as one process).
WORKERS ?= $(shell nproc 2>/dev/null || echo 1)

setup: $(STAMP) data-link system-packages

# The viewer test (tests/test_viewer.py) runs rerun's web viewer in Debian's chromium and reads the
# screenshot with tesseract; installed with apt-get only when missing (CI and developers are root).
SYSTEM_TOOLS := /usr/bin/chromium:chromium /usr/bin/tesseract:tesseract-ocr
system-packages:
	@missing=""; for tool in $(SYSTEM_TOOLS); do \
		[ -x "$${tool%%:*}" ] || missing="$$missing $${tool#*:}"; \
	done; \
	if [ -n "$$missing" ]; then \
		echo "installing$$missing (apt-get)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

# torch first and on its own: pip takes the CPU wheel on disk; letting a dependency pull it
# would fetch a multi-GB CUDA build.
$(STAMP): pyproject.toml requirements.lock
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check torch==2.13.0
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -e '.[test]'
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	touch $(STAMP)

data-link:
	@if [ ! -e $(DATA_LINK) ] && [ -d $(SHARED_DATA) ]; then \
		ln -s "$$(realpath $(SHARED_DATA))" $(DATA_LINK) && echo "linked $(DATA_LINK) -> $(SHARED_DATA)"; \
	fi

test: setup
	$(PY) -m pytest -q -n $(WORKERS) --dist loadfile

demo: setup
	$(VENV)/bin/active-fls demo --workers $(WORKERS)

clean:
	rm -rf $(VENV) runs build *.egg-info
