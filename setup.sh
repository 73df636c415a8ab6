#!/usr/bin/env bash
# One command on a fresh machine: make the environment, install everything, run the main job on a small default.
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# test: pytest, hypothesis, ruff; denoise: Intel OIDN for the draft/final presets; cluster: Ray for --backend ray.
.venv/bin/python -m pip install --quiet -e ".[test,denoise,cluster]"
# Mitsuba's fast variant needs libLLVM 16+: the system's, apt-get's as root or with sudo, else unpacked into .venv.
bash render/libllvm.sh .venv

echo "setup: environment ready in $(pwd)/.venv; running the main job"
bash main_job.sh
