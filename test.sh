#!/usr/bin/env bash
# The test command: lint, format check, then the pytest suite (any failure, or no test run, fails).
set -uo pipefail
cd "$(dirname "$0")"
.venv/bin/ruff check . || exit 1
.venv/bin/ruff format --check . || exit 1
.venv/bin/python -m pytest -q "$@"
code=$?
[ "$code" = 5 ] && echo "test.sh: pytest collected no tests" >&2
exit "$code"
