#!/usr/bin/env bash
# One command on a fresh machine: make the environment, install everything, run the main job on a small default.
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}

make_venv() { "$PYTHON" -m venv .venv || { rm -rf .venv; return 1; }; }
if [ ! -x .venv/bin/python ] && ! make_venv; then
  # Debian and Ubuntu ship the venv module (its ensurepip) apart from Python: python3.X-venv.
  version=$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)
  as_root=none
  if [ "$(id -u)" = 0 ]; then as_root=""; elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then as_root=sudo; fi
  if [ -n "$version" ] && [ "$as_root" != none ] && command -v apt-get >/dev/null; then
    echo "setup: $PYTHON -m venv failed; installing Debian's python$version-venv ${as_root:+with sudo }and trying again"
    { $as_root apt-get update -qq && $as_root apt-get install -y -qq "python$version-venv" >/dev/null; } || true
  fi
  make_venv || {
    echo "setup: error: $PYTHON -m venv failed; install Python's venv module (Debian/Ubuntu: apt-get install" \
      "python3-venv) or set PYTHON to another Python 3.11+, then run bash setup.sh again" >&2
    exit 1
  }
fi
# test: pytest, hypothesis, ruff; denoise: Intel OIDN for the draft/final presets; cluster: Ray for --backend ray.
.venv/bin/python -m pip install --quiet -e ".[test,denoise,cluster]"
# Mitsuba's fast variant needs libLLVM 16+: the system's, apt-get's as root or with sudo, else unpacked into .venv.
bash render/libllvm.sh .venv

echo "setup: environment ready in $(pwd)/.venv; running the main job"
bash main_job.sh
