#!/usr/bin/env bash
# Create .venv and install isp-studio into it (editable), only when it is needed: when .venv has
# no isp-studio yet or pyproject.toml changed since the last install. A stamp in .venv records
# the hash of pyproject.toml and what was installed, so a second start installs nothing and
# needs no network. `--test` also installs the test extra (pytest, hypothesis, playwright,
# ruff, mypy): scripts/test.sh passes it, scripts/serve.sh does not.
set -euo pipefail
cd "$(dirname "$0")/.."
want=app
[ "${1:-}" = "--test" ] && want=test
stamp=.venv/.isp-studio-installed
hash=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ -x .venv/bin/isp-studio ] && [ -f "$stamp" ]; then
    read -r have_hash have_what <"$stamp" || true
    if [ "$have_hash" = "$hash" ] && { [ "$want" = app ] || [ "$have_what" = test ]; }; then
        exit 0
    fi
fi
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
    .venv/bin/python -m pip install --quiet --upgrade pip
fi
if [ "$want" = test ]; then
    .venv/bin/python -m pip install --quiet -e '.[test]'
else
    .venv/bin/python -m pip install --quiet -e .
fi
echo "$hash $want" >"$stamp"
