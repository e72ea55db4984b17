#!/usr/bin/env bash
# Run the test suite:  scripts/test.sh [pytest args]
# Sets up first (scripts/setup.sh), then runs pytest from the repo root; exits with
# pytest's status.
set -euo pipefail

# shellcheck source=scripts/setup.sh
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$GLPIPE_ROOT"

exec "$GLPIPE_VENV_DIR/bin/python" -m pytest tests "$@"
