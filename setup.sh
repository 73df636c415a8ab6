#!/usr/bin/env bash
# One command on a fresh machine: make the environment, install everything, run the main job on a small default.
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}

# Mitsuba's fast LLVM variant needs libLLVM 16 or newer (LLVM 15 aborts the process).
have_llvm() {
  local lib
  for lib in /usr/lib/*-linux-gnu/libLLVM* /usr/lib/llvm-*/lib/libLLVM* /usr/lib64/libLLVM* /usr/local/lib/libLLVM*; do
    [[ $(basename "$lib") =~ ^libLLVM(-|\.so\.)(1[6-9]|[2-9][0-9]) ]] && return 0
  done
  return 1
}
if ! have_llvm; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing Debian's libllvm19 for Mitsuba's llvm_ad_mono variant"
    apt-get update -qq && apt-get install -y -qq libllvm19 >/dev/null || echo "setup: warning: could not install libllvm19"
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null && command -v apt-get >/dev/null; then
    sudo apt-get update -qq && sudo apt-get install -y -qq libllvm19 >/dev/null || echo "setup: warning: could not install libllvm19"
  fi
  have_llvm || echo "setup: warning: no libLLVM 16+ found; rendering falls back to Mitsuba's slower scalar variant." \
    "Install it with: apt-get install libllvm19 (or set DRJIT_LIBLLVM_PATH)"
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# test: pytest, hypothesis, ruff; denoise: Intel OIDN for the draft/final presets; cluster: Ray for --backend ray.
.venv/bin/python -m pip install --quiet -e ".[test,denoise,cluster]"

echo "setup: environment ready in $(pwd)/.venv; running the main job"
bash main_job.sh
