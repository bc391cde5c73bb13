# One entry point for set-up, tests, the demo and the benchmarks.
#   make test   create .venv (python3.12), install the package with its extras, run ruff and pytest
#   make demo   same set-up, then run the main job, lvtg-demo (the two-stage pipeline on the simulated
#               benchmark at a small budget; --data=synthetic runs it on the synthetic dataset)
# The first install downloads a few GB (torch from PyPI).

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
# python3.12 on PATH, or a pyenv-installed 3.12 when PATH only has a pyenv shim that does not resolve.
PYTHON312 ?= $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do \
	"$$p" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1 && { echo "$$p"; break; }; done)
STAMP := $(VENV)/.installed

.PHONY: setup sysdeps test lint pytest demo bench clean

$(STAMP): pyproject.toml
	@test -n "$(PYTHON312)" || { echo "error: python3.12 not found (lerobot 0.6 needs Python >= 3.12)"; exit 1; }
	@test -x $(PY) || $(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	@touch $(STAMP)

# System libraries from Debian's packages: Mesa's software OpenGL for headless MuJoCo rendering (the simulated
# benchmark), and FFmpeg 5.1's shared libraries, which torchcodec loads to decode LeRobot's videos (without
# them LeRobot falls back to pyav and logs a traceback per FFmpeg version it tried).
GL_PACKAGES := libosmesa6 libegl1 libgl1-mesa-dri
FFMPEG_PACKAGES := libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4
sysdeps:
	@missing=""; \
	ldconfig -p | grep -q libOSMesa.so || missing="$(GL_PACKAGES)"; \
	ldconfig -p | grep -q 'libavutil.so.57 ' || missing="$$missing $(FFMPEG_PACKAGES)"; \
	if [ -n "$$missing" ]; then \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
		else echo "warning: missing system packages; install them with: apt-get install $$missing"; fi; \
	fi

setup: sysdeps $(STAMP)

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

pytest: setup
	HF_HUB_OFFLINE=1 $(VENV)/bin/pytest -q

test: lint pytest

demo: setup
	HF_HUB_OFFLINE=1 $(VENV)/bin/lvtg-demo

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; HF_HUB_OFFLINE=1 $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
