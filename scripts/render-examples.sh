#!/usr/bin/env bash
# Render the example gallery:  scripts/render-examples.sh [-o DIR] [more `glpipe gallery` args]
# Sets up first (scripts/setup.sh). DIR defaults to out/gallery in the repo root; a
# relative DIR given here is taken relative to the directory you ran this from.
set -euo pipefail

caller_pwd="$PWD"
# shellcheck source=scripts/setup.sh
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$GLPIPE_ROOT"

abs() { case "$1" in /*) echo "$1" ;; *) echo "$caller_pwd/$1" ;; esac; }

out="$GLPIPE_ROOT/out/gallery"
args=()
while [ $# -gt 0 ]; do
    case "$1" in
        -o|--output)
            [ $# -ge 2 ] || { echo "render-examples.sh: $1 needs a directory" >&2; exit 2; }
            out="$(abs "$2")"; shift 2 ;;
        -o?*) out="$(abs "${1#-o}")"; shift ;;
        --output=*) out="$(abs "${1#--output=}")"; shift ;;
        *) args+=("$1"); shift ;;
    esac
done

exec "$GLPIPE_VENV_DIR/bin/glpipe" gallery -o "$out" ${args[@]+"${args[@]}"}
