"""glpipe's pytest plugin: golden-image regression tests for rendered scenes.

Registered through the ``pytest11`` entry point, so it is active wherever glpipe is
installed (``-p no:glpipe`` turns it off). A test is a few lines::

    def test_barn(render_regression):
        render_regression.check("scenes/barn.toml", size=(256, 256))

``check`` renders with GL, compares with ``<test dir>/golden/<test name>.png`` and checks
GL against the NumPy reference too (see ``glpipe.testing.regression`` for the policy, set per
call or in ``[tool.glpipe]`` of the rootdir's pyproject.toml).

Options: ``--glpipe-update`` writes missing or changed goldens; ``--glpipe-results DIR``
(default ``<rootdir>/glpipe-results``) is where failures' images, figures and the run's
``glpipe-report.html`` go; glpipe lists the files it makes there in ``.glpipe-results``
and deletes only those at the next run, and refuses a folder that is neither empty nor
its own. Ini option ``glpipe_golden_dir`` (default ``golden``, relative
to each test file's directory). Works under pytest-xdist: each worker renders with its
own GL context and writes to its own subdirectory; the controller writes the report.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from glpipe.testing import regression as _rg
from glpipe.errors import GlpipeError


class _State:
    def __init__(self, config, results_dir: Path, worker: str, policy: dict):
        self.config = config
        self.results_dir = results_dir
        self.worker = worker
        self.policy = policy
        self.update = bool(config.getoption("glpipe_update"))
        self.controller = not hasattr(config, "workerinput")
        self.collected = None


_STATE = pytest.StashKey[_State]()


def pytest_addoption(parser):
    group = parser.getgroup("glpipe", "glpipe render regression (the render_regression fixture)")
    group.addoption("--glpipe-update", action="store_true", dest="glpipe_update", default=False,
                    help="write missing or changed golden images (and depth goldens) instead of failing")
    group.addoption("--glpipe-results", metavar="DIR", dest="glpipe_results", default=None,
                    help="where failing checks' images, figures and glpipe-report.html go "
                         "(default: <rootdir>/glpipe-results)")
    parser.addini("glpipe_golden_dir", default="golden",
                  help="golden image folder, relative to each test file's directory (default: golden)")


def _results_dir(config) -> Path:
    opt = config.getoption("glpipe_results")
    if opt:
        return (Path(config.invocation_params.dir) / os.path.expanduser(opt)).resolve()
    return (config.rootpath / "glpipe-results").resolve()


def pytest_configure(config):
    try:
        policy = _rg.load_config(config.rootpath)
    except GlpipeError as e:
        raise pytest.UsageError(str(e)) from None
    workerinput = getattr(config, "workerinput", None)
    if workerinput is not None:          # an xdist worker: the controller says where
        results = Path(workerinput.get("glpipe_results") or _results_dir(config))
        worker = str(workerinput.get("workerid", "gw"))
    else:
        results = _results_dir(config)
        worker = "main"
        try:
            # this run's report lists this run's failures only; only glpipe's own files go,
            # and a folder that is neither empty nor glpipe's is refused before any test
            _rg.clear_results(results)
        except GlpipeError as e:
            raise pytest.UsageError(f"--glpipe-results: {e}") from None
    config.stash[_STATE] = _State(config, results, worker, policy)


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """xdist (controller): hand each worker the resolved results directory."""
    state = node.config.stash.get(_STATE, None)
    if state is not None:
        node.workerinput["glpipe_results"] = str(state.results_dir)


class RenderRegression:
    """The ``render_regression`` fixture's object; see :meth:`check`."""

    def __init__(self, request):
        self._request = request
        self._state: _State = request.config.stash[_STATE]
        self._names: set[str] = set()

    @property
    def golden_dir(self) -> Path:
        ini = self._request.config.getini("glpipe_golden_dir") or "golden"
        return (self.test_dir / os.path.expanduser(ini)).resolve()

    @property
    def test_dir(self) -> Path:
        return Path(self._request.path).resolve().parent

    def check(self, scene_or_path, size=None, name=None, backend="gl", color_tolerance=None,
              pixels=None, position_tolerance=None, depth=False, depth_tolerance=None,
              reference=True, flip=None, mode=None, subpixel_bits=None) -> None:
        """Render ``scene_or_path`` (a ``Scene`` or a scene file relative to the test file)
        at ``size`` = (width, height) with ``backend`` and compare it with the golden
        ``<golden dir>/<name>.png`` (default name: the test's, parameters sanitised); with
        ``depth=True`` also ``<name>.depth.npy``. ``reference=True`` also renders with the
        NumPy reference and fails when GL disagrees with it. ``mode``: "exact" or
        "conformance" (default: exact on llvmpipe, conformance on any other driver; in
        conformance mode GL must lie within what the GL specification allows and the golden
        is the reference's image: one golden for every driver; ``subpixel_bits``: the
        GL_SUBPIXEL_BITS it assumes, default the GL driver's own). Tolerances: see
        ``glpipe.testing.regression``. Raises AssertionError naming the largest difference, where
        it is, and the run's HTML report.
        """
        __tracebackhide__ = True
        key = name if name is not None else _rg.default_name(self._request.node.nodeid)
        if key in self._names:
            raise ValueError(f"render_regression.check() called twice with the golden name {key!r} "
                             "in one test; pass name= to tell the goldens apart")
        self._names.add(key)
        st = self._state
        ctx = _rg.CheckContext(
            nodeid=self._request.node.nodeid, test_dir=self.test_dir, golden_dir=self.golden_dir,
            results_dir=st.results_dir, worker=st.worker, rootdir=Path(st.config.rootpath),
            invocation_dir=Path(st.config.invocation_params.dir), update=st.update, config=st.policy)
        result = _rg.run_check(ctx, scene_or_path, size=size, name=key, backend=backend,
                               color_tolerance=color_tolerance, pixels=pixels,
                               position_tolerance=position_tolerance, depth=depth,
                               depth_tolerance=depth_tolerance, reference=reference, flip=flip,
                               mode=mode, subpixel_bits=subpixel_bits)
        if not result.ok:
            raise AssertionError(result.message)


@pytest.fixture
def render_regression(request) -> RenderRegression:
    """Golden-image checks of rendered scenes: ``render_regression.check("scene.toml", size=(w, h))``."""
    return RenderRegression(request)


def _collect(state: _State):
    if state.collected is None:
        records, updates = _rg.collect(state.results_dir)
        report = _rg.write_report(state.results_dir, records, updates) if records else None
        state.collected = (records, updates, report)
    return state.collected


def pytest_sessionfinish(session):
    state = session.config.stash.get(_STATE, None)
    if state is not None and state.controller:
        _collect(state)      # merge every worker's records into one report


def pytest_terminal_summary(terminalreporter, config):
    state = config.stash.get(_STATE, None)
    if state is None or not state.controller:
        return
    records, updates, report = _collect(state)
    if not records and not updates:
        return
    tr = terminalreporter
    tr.section("glpipe render regression")
    for u in updates:
        tr.write_line(f"{u['action']} {u['shown']}  ({u['summary']})")
    if updates:
        tr.write_line(f"{len(updates)} golden file{'s' * (len(updates) != 1)} written")
    if records:
        n = sum(len(r["failures"]) for r in records)
        tr.write_line(f"{len(records)} failing check{'s' * (len(records) != 1)} "
                      f"({n} comparison{'s' * (n != 1)}); report: {report}")
