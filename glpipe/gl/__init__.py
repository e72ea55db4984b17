"""The OpenGL path: ``context`` (headless EGL/OSMesa contexts), ``renderer`` (the draw) and
``shaders`` (loading the GLSL files, ``#include`` with file:line kept). Only ``context`` and
``renderer`` import moderngl; nothing in the scene model, the formats, ``compare`` or
``glpipe.reference`` imports anything from here."""
