# monoshot: the README's two commands are `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
# BlazePose for the offline pose backend: fetched (pip download) and converted at install time only
POSE_MODEL := worker/models/pose_landmark_full.onnx
export MONOSHOT_DATA_DIR ?= $(CURDIR)/data

.PHONY: run test test-fast bench lint system-deps venv clean pose-model

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e .
	touch $@

$(TEST_STAMP): pyproject.toml $(STAMP)
	$(PIP) install -q -e '.[test,train]'
	touch $@

venv: $(STAMP)

pose-model: $(POSE_MODEL)

# Skipped when the file exists; needs the test extras (onnx) for the conversion.
$(POSE_MODEL): | $(TEST_STAMP)
	$(VENV)/bin/monoshot models install --pose

# Debian packages the tests need: ffmpeg (the renderer's H.264 encoder) and chromium (browser tests).
system-deps:
	@missing=""; \
	command -v ffmpeg >/dev/null || missing="$$missing ffmpeg"; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# Migrate, then the API on http://127.0.0.1:8000 and one worker; Ctrl-C stops both.
run: $(STAMP)
	mkdir -p $(MONOSHOT_DATA_DIR)
	$(VENV)/bin/monoshot run --host 127.0.0.1 --port 8000

test: system-deps $(TEST_STAMP) $(POSE_MODEL)
	$(PY) -m pytest -p no:cacheprovider -q

test-fast: $(TEST_STAMP)
	$(PY) -m pytest -p no:cacheprovider -q -m "not slow and not browser"

bench: system-deps $(TEST_STAMP)
	$(PY) bench/accuracy.py
	$(PY) bench/speed.py

lint: $(TEST_STAMP)
	$(VENV)/bin/ruff check app worker web tests bench
	$(VENV)/bin/lint-imports

clean:
	rm -rf $(VENV) .pytest_cache
