#!/usr/bin/env bash
# Refresh requirements.lock on purpose: a fresh venv with the newest packages the index serves
# (torch stays at its CPU pin), the whole suite run on it, and the lock rewritten only when the
# suite passes. Usage: bash scripts/lock.sh   (takes the suite's time, about 10 min on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PY" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q --upgrade pip
"$tmp/venv/bin/python" -m pip install -q 'torch==2.13.0'
"$tmp/venv/bin/python" -m pip install -q -e '.[test]'
{
  echo "# Every package at the version the suite passed with; written by scripts/lock.sh on $(date -u +%F)."
  echo "# scripts/setup.sh installs with -c requirements.lock; refresh on purpose with scripts/lock.sh."
  echo "pip==$("$tmp/venv/bin/python" -m pip --version | awk '{print $2}')"
  "$tmp/venv/bin/python" -m pip freeze --exclude-editable | grep -v '^-e ' | sed 's/^torch==\(.*\)+cpu$/torch==\1/'
} > "$tmp/requirements.lock"
echo "lock: running the suite on the new versions"
ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 "$tmp/venv/bin/python" -m pytest
cp "$tmp/requirements.lock" requirements.lock
echo "lock: requirements.lock rewritten ($(grep -vc '^#' requirements.lock) packages); rerun scripts/setup.sh"
