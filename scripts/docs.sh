#!/usr/bin/env bash
# Build the documentation site:  scripts/docs.sh [-o DIR] [more `mkdocs build` args]
# Sets up first (scripts/setup.sh, which installs the `docs` extra: mkdocs, mkdocs-material,
# mkdocstrings), then runs `mkdocs build --strict`: a broken link, a missing page or a
# docstring mkdocstrings cannot render fails the build. DIR defaults to site/ in the repo root
# (git-ignored); a relative DIR is taken relative to the directory you ran this from.
set -euo pipefail

caller_pwd="$PWD"
export GLPIPE_SETUP_DOCS=1
# shellcheck source=scripts/setup.sh
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$GLPIPE_ROOT"

abs() { case "$1" in /*) echo "$1" ;; *) echo "$caller_pwd/$1" ;; esac; }

out="$GLPIPE_ROOT/site"
args=()
while [ $# -gt 0 ]; do
    case "$1" in
        -o|--output)
            [ $# -ge 2 ] || { echo "docs.sh: $1 needs a directory" >&2; exit 2; }
            out="$(abs "$2")"; shift 2 ;;
        *) args+=("$1"); shift ;;
    esac
done

# Material's banner about MkDocs 2.0 is printed on every build; the log has the build's own lines only
export NO_MKDOCS_2_WARNING=1
exec "$GLPIPE_VENV_DIR/bin/python" -m mkdocs build --strict --site-dir "$out" ${args[@]+"${args[@]}"}
