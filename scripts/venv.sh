#!/usr/bin/env bash
# usage: scripts/venv.sh NAME REQUIREMENTS — a venv at target/NAME-venv with the pinned
# REQUIREMENTS, rebuilt only when that file changes (Debian's python3-venv installed when
# `python3 -m venv` is missing). Prints the venv's python.
set -euo pipefail
cd "$(dirname "$0")/.."
name=$1
req=$2
venv=target/$name-venv
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$req" "$venv/requirements.txt"; then
  if ! python3 -m venv --clear "$venv" >/dev/null 2>&1; then
    echo "$name-venv: python3 -m venv failed; installing Debian's python3-venv" >&2
    if [ "$(id -u)" = 0 ]; then apt-get install -y -qq python3-venv >&2; else sudo apt-get install -y -qq python3-venv >&2; fi
    python3 -m venv --clear "$venv"
  fi
  "$venv/bin/pip" install -q --disable-pip-version-check -r "$req" >&2
  cp "$req" "$venv/requirements.txt"
fi
echo "$PWD/$venv/bin/python"
