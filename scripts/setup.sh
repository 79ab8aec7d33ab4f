#!/usr/bin/env bash
# Set up fsai-tools on a fresh machine: Debian packages (as root), a venv, the package.
# Usage: bash scripts/setup.sh        (idempotent; re-run after pulling)
set -euo pipefail
cd "$(dirname "$0")/.."

DEBS=(libusb-1.0-0 mrpt-apps)
missing=()
for d in "${DEBS[@]}"; do
  dpkg-query -W -f='${Status}' "$d" 2>/dev/null | grep -q 'install ok installed' || missing+=("$d")
done
if ((${#missing[@]})); then
  if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null; then
    echo "setup: installing Debian packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "setup: missing Debian packages: ${missing[*]}" >&2
    echo "setup:   sudo apt-get install ${missing[*]}" >&2
    echo "setup:   (libusb-1.0-0 is needed by Open3D; mrpt-apps gives kf-slam for the MRPT SLAM variants)" >&2
  fi
fi

PY=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
  "$PY" -m venv .venv
fi
# Every package at the version in requirements.lock (the versions the suite passed with), so
# the same commands give the same set-up whatever the index publishes next; scripts/lock.sh
# refreshes the lock on purpose and reruns the suite.
LOCK=(-c requirements.lock)
.venv/bin/python -m pip install -q "${LOCK[@]}" --upgrade pip
# The CPU build of torch first, pinned: an unpinned torch pulls a multi-GB CUDA build.
.venv/bin/python -m pip install -q "${LOCK[@]}" 'torch==2.13.0'
.venv/bin/python -m pip install -q "${LOCK[@]}" -e '.[test]'
echo "setup: done (.venv/bin/fsai)"
