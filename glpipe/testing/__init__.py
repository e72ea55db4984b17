"""Checking images: ``comparison`` (the pixel-by-pixel policy), ``regression`` (goldens) and
``pytest_plugin`` (the ``render_regression`` fixture); ``shader_test`` runs piglit's
``.shader_test`` files on the GL driver and on the reference's CPU model."""
