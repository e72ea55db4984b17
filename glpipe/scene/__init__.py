"""The scene model: what is drawn (``model``), the built-in meshes (``primitives``), the
transforms, per-vertex geometry, procedural textures, and ``prepare``, the render-ready
float32 form both renderers draw from."""
from glpipe.scene.model import Camera, Light, Material, MATERIAL_PRESETS, Mesh, Object, Scene, Texture

__all__ = ["Camera", "Light", "Material", "MATERIAL_PRESETS", "Mesh", "Object", "Scene", "Texture"]
