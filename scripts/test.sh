#!/usr/bin/env bash
# Run the test suite:  scripts/test.sh [pytest args]   (-n 0: in one process)
# Sets up first (scripts/setup.sh), then runs pytest from the repo root; exits with
# pytest's status.
set -euo pipefail

# the tests also need headless Chromium (the gallery page is checked in a real browser)
export GLPIPE_SETUP_TEST=1
# shellcheck source=scripts/setup.sh
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$GLPIPE_ROOT"

# in worker processes (pytest-xdist, in the test extra): one per core, at most 4 (each holds a GL
# context and the reference's frames), unless the arguments choose (-n N, -n 0 for one process)
workers=()
case " $* " in
    *" -n "*|*" -n="*|*" --numprocesses"*|*" -p no:xdist "*) ;;
    *) cores="$(nproc 2>/dev/null || echo 1)"
       [ "$cores" -gt 4 ] && cores=4
       [ "$cores" -gt 1 ] && workers=(-n "$cores") ;;
esac
exec "$GLPIPE_VENV_DIR/bin/python" -m pytest tests "${workers[@]}" "$@"
