"""Checking images: ``comparison`` (the pixel-by-pixel policy), ``regression`` (goldens) and
``pytest_plugin`` (the ``render_regression`` fixture)."""
