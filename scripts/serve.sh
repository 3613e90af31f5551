#!/usr/bin/env bash
# Set up and start the studio on the default scenario and preset; extra arguments go to serve.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/isp-studio serve "$@"
