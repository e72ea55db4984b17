#!/usr/bin/env bash
# Idempotent set-up for glpipe: the Debian packages for headless OpenGL, a Python
# >= 3.11, and a virtual environment with `pip install -e '.[test]'`.
#
#   bash scripts/setup.sh              # from any directory
#   source scripts/setup.sh            # same, and sets GLPIPE_ROOT / GLPIPE_VENV_DIR
#
#   bash scripts/setup.sh --with-browser   # also the test suite's headless browser
#
# Environment:
#   GLPIPE_VENV    where the virtual environment lives (default: <repo>/.venv)
#   GLPIPE_PYTHON  the interpreter to create it with (default: the first of
#                  python3.11 python3.12 python3.13 python3 that is >= 3.11)
#   GLPIPE_SETUP_TEST=1  set up for the tests: also Debian's `chromium`, which the
#                  gallery's browser test drives headless (the default when this file
#                  is sourced by scripts/test.sh, or given --with-browser; as root it
#                  is installed, otherwise the apt line is printed and that test skips)
#   GLPIPE_SETUP_DOCS=1  also the `docs` extra (mkdocs, mkdocs-material, mkdocstrings), which
#                  scripts/docs.sh sets; once installed it is kept by later runs
#
# A second run does nothing unless pyproject.toml changed since the last install
# (its sha256 is kept in <venv>/.glpipe-install-stamp) or the venv is missing/broken.

GLPIPE_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
GLPIPE_VENV_DIR="${GLPIPE_VENV:-$GLPIPE_ROOT/.venv}"
case "$GLPIPE_VENV_DIR" in
    /*) ;;
    *) GLPIPE_VENV_DIR="$PWD/$GLPIPE_VENV_DIR" ;;   # relative to where we were called from
esac
# Setting up for the tests? (--with-browser, GLPIPE_SETUP_TEST=1, or sourced by test.sh)
GLPIPE_SETUP_TEST="${GLPIPE_SETUP_TEST:-0}"
for _glpipe_arg in "$@"; do
    [ "$_glpipe_arg" = "--with-browser" ] && GLPIPE_SETUP_TEST=1
done
unset _glpipe_arg
if [ "${BASH_SOURCE[1]:-}" != "" ] && [ "$(basename "${BASH_SOURCE[1]}")" = "test.sh" ]; then
    GLPIPE_SETUP_TEST=1
fi

glpipe_setup() (
    # A subshell: `cd` and the helpers below don't leak into a shell that sources us.
    ROOT="$GLPIPE_ROOT"
    VENV="$GLPIPE_VENV_DIR"
    STAMP="$VENV/.glpipe-install-stamp"
    APT_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 glslang-tools spirv-tools"
    TEST_APT_PKGS="chromium"     # only with GLPIPE_SETUP_TEST=1 (scripts/test.sh)
    MIN_PY="3.11"

    say() { echo "glpipe setup: $*" >&2; }
    die() { echo "glpipe setup: error: $*" >&2; exit 1; }
    is_root() { [ "$(id -u)" = 0 ]; }

    cd "$ROOT" || die "cannot cd to the repo root $ROOT"
    [ -f pyproject.toml ] || die "$ROOT/pyproject.toml not found; is $ROOT a glpipe checkout?"

    apt_updated=0
    apt_install() {   # apt_install PKG...  (root only)
        if [ "$apt_updated" = 0 ]; then
            say "apt-get update"
            DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null \
                || die "apt-get update failed; check the network / apt sources and rerun"
            apt_updated=1
        fi
        say "apt-get install -y $*"
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >/dev/null \
            || die "apt-get install -y $* failed; run it by hand to see why, then rerun"
    }

    # --- 1. Debian packages for headless GL (EGL via Mesa, and OSMesa), and glslang + spirv-opt
    #        for the reference's CPU model of the shaders (glpipe/reference/glsl) ---------
    if command -v dpkg-query >/dev/null 2>&1; then
        missing=""
        for pkg in $APT_PKGS; do
            status="$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)"
            [ "$status" = "install ok installed" ] || missing="$missing $pkg"
        done
        missing="${missing# }"
        if [ -n "$missing" ]; then
            if is_root; then
                # shellcheck disable=SC2086  # a word list on purpose
                apt_install $missing
            else
                echo "glpipe setup: error: these Debian packages for headless OpenGL are missing: $missing" >&2
                echo "Install them with:" >&2
                echo "    sudo apt-get install -y $missing" >&2
                echo "then rerun $0." >&2
                exit 1
            fi
        fi
    else
        say "no dpkg-query (not Debian/Ubuntu?): make sure EGL (Mesa) and OSMesa libraries are installed"
    fi

    # --- 1b. For the tests: headless Chromium (the gallery's browser test) -------
    if [ "$GLPIPE_SETUP_TEST" = 1 ] && command -v dpkg-query >/dev/null 2>&1; then
        status="$(dpkg-query -W -f='${Status}' "$TEST_APT_PKGS" 2>/dev/null || true)"
        if [ "$status" != "install ok installed" ]; then
            if is_root; then
                apt_install $TEST_APT_PKGS
            else
                say "the gallery's browser test needs Debian's chromium (it skips without it; CI needs it):"
                echo "    sudo apt-get install -y $TEST_APT_PKGS" >&2
            fi
        fi
    fi

    # --- 2. A Python >= 3.11 ---------------------------------------------------
    py_ok() {   # py_ok EXE: runs, and is >= MIN_PY (pyenv shims for absent versions fail here)
        "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' >/dev/null 2>&1
    }

    venv_ok() {   # the venv's interpreter runs, is new enough, and has pip
        [ -x "$VENV/bin/python" ] && py_ok "$VENV/bin/python" \
            && "$VENV/bin/python" -m pip --version >/dev/null 2>&1
    }

    pick_python() {
        local cand
        if [ -n "${GLPIPE_PYTHON:-}" ]; then
            py_ok "$GLPIPE_PYTHON" || die "GLPIPE_PYTHON=$GLPIPE_PYTHON does not run or is older than $MIN_PY"
            echo "$GLPIPE_PYTHON"; return
        fi
        for cand in python3.11 python3.12 python3.13 python3; do
            if command -v "$cand" >/dev/null 2>&1 && py_ok "$cand"; then
                echo "$cand"; return
            fi
        done
        local found
        found="$(python3 --version 2>&1 || echo 'no python3 at all')"
        die "glpipe needs Python >= $MIN_PY; none of python3.11 python3.12 python3.13 python3 on PATH is ($found). Install one (Debian 12: apt-get install -y python3 python3-venv) or set GLPIPE_PYTHON=/path/to/python3.11"
    }

    # --- 3. The virtual environment --------------------------------------------
    if ! venv_ok; then
        if [ -e "$VENV" ] && [ -n "$(ls -A "$VENV" 2>/dev/null)" ]; then
            if [ -f "$VENV/pyvenv.cfg" ]; then
                say "the virtual environment at $VENV is broken or too old; recreating it"
                rm -rf "$VENV" || die "cannot remove the broken virtual environment $VENV"
            else
                die "$VENV exists but is not a virtual environment; remove it or set GLPIPE_VENV elsewhere"
            fi
        fi
        PY="$(pick_python)" || exit 1
        pyver="$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
        say "creating the virtual environment $VENV with $PY ($pyver)"
        if ! "$PY" -m venv "$VENV" >/dev/null 2>&1; then
            rm -rf "$VENV"
            # Debian splits venv/ensurepip into python3-venv (python3.X-venv).
            venv_pkgs="python3-venv"
            if command -v apt-cache >/dev/null 2>&1 \
                    && apt-cache show "python$pyver-venv" >/dev/null 2>&1; then
                venv_pkgs="$venv_pkgs python$pyver-venv"
            fi
            if command -v apt-get >/dev/null 2>&1 && is_root; then
                say "'$PY -m venv' is unavailable; installing $venv_pkgs"
                # shellcheck disable=SC2086  # a word list on purpose
                apt_install $venv_pkgs
                "$PY" -m venv "$VENV" || { rm -rf "$VENV"; die "'$PY -m venv $VENV' still fails after installing $venv_pkgs"; }
            elif command -v apt-get >/dev/null 2>&1; then
                echo "glpipe setup: error: '$PY -m venv' is unavailable (Debian ships it separately). Install it with:" >&2
                echo "    sudo apt-get install -y $venv_pkgs" >&2
                echo "then rerun $0." >&2
                exit 1
            else
                "$PY" -m venv "$VENV"   # show the real error
                rm -rf "$VENV"
                die "'$PY -m venv $VENV' failed (see above)"
            fi
        fi
        venv_ok || die "the new virtual environment $VENV has no working python/pip"
        rm -f "$STAMP"
    fi

    # --- 4. pip install -e '.[test]', only when pyproject.toml changed ------------
    # The stamp also records the repo root (an editable install points at one checkout) and
    # the extras; the docs extra, once asked for (GLPIPE_SETUP_DOCS=1, scripts/docs.sh), stays
    # in the list, so test.sh and docs.sh run one after the other do not reinstall in turn.
    have="$(cat "$STAMP" 2>/dev/null || true)"
    extras="test"
    case "$have" in *" test,docs") extras="test,docs" ;; esac
    if [ "${GLPIPE_SETUP_DOCS:-0}" = 1 ]; then extras="test,docs"; fi
    want="$("$VENV/bin/python" -c 'import hashlib, sys; print(hashlib.sha256(open(sys.argv[1], "rb").read()).hexdigest(), sys.argv[2], sys.argv[3])' \
            "$ROOT/pyproject.toml" "$ROOT" "$extras")" || die "cannot hash $ROOT/pyproject.toml"
    if [ "$want" != "$have" ]; then
        say "installing glpipe (editable, with the $extras extras) into $VENV"
        # PEP 660 editable installs need pip >= 21.3.
        if ! "$VENV/bin/python" -c 'import sys, pip; sys.exit(0 if tuple(int(x) for x in pip.__version__.split(".")[:2]) >= (21, 3) else 1)' 2>/dev/null; then
            "$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip \
                || die "upgrading pip in $VENV failed (needs PyPI); rerun when the network is back"
        fi
        if ! "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[$extras]"; then
            rm -f "$STAMP"
            die "pip install -e '.[$extras]' into $VENV failed (pip's message is above): check pyproject.toml and access to PyPI, then rerun $0"
        fi
        echo "$want" > "$STAMP" || die "cannot write $STAMP"
    fi
)

if [ "${BASH_SOURCE[0]}" != "$0" ]; then
    # sourced: leave GLPIPE_ROOT / GLPIPE_VENV_DIR set for the caller
    glpipe_setup || return $?
else
    glpipe_setup
    exit $?
fi
