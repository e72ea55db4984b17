"""Shared fixtures. One fixture owns the GL context; every test is checked for GL errors."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


@pytest.fixture(scope="session")
def gl_context():
    """The test session's headless GL context (EGL, or $GLPIPE_BACKEND), created once.

    It is the same cached context ``glpipe.render(backend="gl")`` uses, so tests that
    render through the public API and tests that draw with moderngl directly share it.
    Yields the ``glpipe.gl.context.GLContext``; ``.ctx`` is the moderngl context.
    """
    from glpipe.gl.context import get_context
    ctx = get_context()
    yield ctx


def _live_contexts():
    """Every GL context the library holds, the default (EGL) one last so it stays current."""
    mod = sys.modules.get("glpipe.gl.context")
    return sorted(mod._contexts.values(), key=lambda c: c.backend == "egl") if mod else []


@pytest.fixture(autouse=True)
def _no_gl_errors():
    """Fail a test that leaves a GL error behind (or starts with one left by another)."""
    for c in _live_contexts():
        c.make_current()
        err = c.ctx.error
        c.release_current()      # a test may render from other threads
        assert err == "GL_NO_ERROR", f"GL error pending before the test ({c.backend})"
    yield
    for c in _live_contexts():
        c.make_current()
        err = c.ctx.error
        c.release_current()
        assert err == "GL_NO_ERROR", f"the test left {err} on the {c.backend} context"


@pytest.fixture(params=["gl", "reference"])
def backend(request):
    """Both renderers: tests that take ``backend`` run once on each."""
    if request.param == "gl":
        request.getfixturevalue("gl_context")
    return request.param


def render_pair(scene, width=None, height=None, gl_backend="gl"):
    import glpipe
    return (glpipe.render(scene, width, height, backend=gl_backend),
            glpipe.render(scene, width, height, backend="reference"))
