"""The OpenGL path. Importing this package imports moderngl; nothing else in glpipe
(the scene model, the loader, compare) and nothing in ``reference`` does."""
