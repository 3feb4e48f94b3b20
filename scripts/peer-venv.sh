#!/usr/bin/env bash
# A venv under target/ with the identification peer's numpy and scipy, pinned in
# scripts/peer-requirements.txt. Prints the venv's python:
#   cargo run --release -p lar-core --bin lar -- bench --python "$(scripts/peer-venv.sh)"
exec "$(dirname "$0")/venv.sh" peer scripts/peer-requirements.txt
