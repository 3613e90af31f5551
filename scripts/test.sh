#!/usr/bin/env bash
# Set up everything the tests need on a fresh machine, then run the whole suite.
# Debian's chromium drives the browser tests (Playwright never downloads a browser here).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq
        apt-get install -y -qq chromium >/dev/null
    else
        echo "scripts/test.sh: Debian's chromium is missing: sudo apt-get install chromium" >&2
        exit 2
    fi
fi

bash scripts/setup.sh
exec .venv/bin/python -m pytest "$@"
