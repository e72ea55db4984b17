#!/usr/bin/env bash
# Run the test suite:  scripts/test.sh [pytest args]
# Sets up first (scripts/setup.sh), then runs pytest from the repo root; exits with
# pytest's status.
set -euo pipefail

# the tests also need headless Chromium (the gallery page is checked in a real browser)
export GLPIPE_SETUP_TEST=1
# shellcheck source=scripts/setup.sh
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$GLPIPE_ROOT"

exec "$GLPIPE_VENV_DIR/bin/python" -m pytest tests "$@"
