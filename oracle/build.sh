#!/usr/bin/env bash
# Build the graspnetAPI 1.2.11 "oracle" venv that the tests compare against.
#
#   bash oracle/build.sh VENV_DIR        (e.g. .oracle-venv)
#
# Creates VENV_DIR from scratch with Python 3.11, installs the pinned set in
# oracle/requirements.txt (--no-deps: that file is the whole environment), builds grasp_nms
# 1.0.2 and graspnetAPI 1.2.11 from their sdists against it, and ends with oracle/check.py.
# If VENV_DIR already holds a venv that passes oracle/check.py, it exits 0 at once.
# Environment: PYTHON (default python3) must be CPython 3.11. open3d needs the Debian package
# libusb-1.0-0 (`make system-deps` installs it).
set -euo pipefail

if [ $# -ne 1 ] || [ -z "$1" ]; then
  echo "usage: bash oracle/build.sh VENV_DIR" >&2
  exit 2
fi
VENV=$1
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REQS=$HERE/requirements.txt
CHECK=$HERE/check.py
PYTHON=${PYTHON:-python3}
GRASPNETAPI=graspnetapi==1.2.11
GRASP_NMS=grasp_nms==1.0.2
SECONDS=0

step() { echo "[oracle] [${SECONDS} s] $*"; }

if [ -x "$VENV/bin/python" ]; then
  step "$VENV exists: running oracle/check.py"
  if "$VENV/bin/python" "$CHECK"; then
    step "$VENV is ready (nothing to do)"
    exit 0
  fi
  if [ ! -f "$VENV/pyvenv.cfg" ]; then
    echo "[oracle] $VENV is not a venv (no pyvenv.cfg) and fails the check; not deleting it" >&2
    exit 1
  fi
  step "check failed: rebuilding $VENV from scratch"
  rm -rf "$VENV"
elif [ -e "$VENV" ]; then
  if [ ! -f "$VENV/pyvenv.cfg" ]; then
    echo "[oracle] $VENV exists and is not a venv; not touching it" >&2
    exit 1
  fi
  step "removing the incomplete venv $VENV"
  rm -rf "$VENV"
fi

step "1/5 checking the interpreter ($PYTHON)"
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  echo "[oracle] $PYTHON is $("$PYTHON" -V 2>&1); the oracle pins are for CPython 3.11 (set PYTHON=...)" >&2
  exit 1
fi

step "2/5 creating the venv $VENV"
"$PYTHON" -m venv "$VENV"
PY=$VENV/bin/python

step "3/5 installing the pinned dependencies of oracle/requirements.txt (wheels only, no resolver)"
"$PY" -m pip install --quiet --no-deps --only-binary=:all: -r "$REQS"

step "4/5 building $GRASP_NMS from its sdist (Cython/C++, against the installed numpy)"
"$PY" -m pip install --quiet --no-deps --no-build-isolation --no-binary=grasp_nms "$GRASP_NMS"

step "5/5 installing $GRASPNETAPI from its sdist without its dependency pins (numpy==1.20.3, ...)"
"$PY" -m pip install --quiet --no-deps --no-build-isolation "$GRASPNETAPI"

step "checking: $PY oracle/check.py"
"$PY" "$CHECK"
step "built $VENV in ${SECONDS} s ($(du -sh "$VENV" | cut -f1))"
