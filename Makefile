# Two entry points: `make demo` (the main job, end to end) and `make test` (the whole suite).
# Both create or reuse .venv with the pinned set from requirements.lock.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SHARED_DATA := ../shared/data/marine-debris-turntable
DATA_LINK := data/marine-debris-turntable

.PHONY: setup test demo data-link clean

setup: $(STAMP) data-link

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
	$(PY) -m pytest -q

demo: setup
	$(VENV)/bin/active-fls demo

clean:
	rm -rf $(VENV) runs build *.egg-info
