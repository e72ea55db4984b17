"""Meshes from PLY, STL, OFF and glTF/GLB files, read by trimesh (the optional extra
``pip install 'glpipe[formats]'``; trimesh is imported only when such a file is read).

``load_mesh_file(path)`` -> a list of :class:`MeshPart` (one per geometry of the file's
scene, each moved by its node's transform into the file's frame), each with the Mesh, the
file's material mapped onto the lecture's coefficients (None where the file has none) and
its textures. ``mesh_from_trimesh`` / ``Mesh.from_trimesh`` convert one ``trimesh.Trimesh``.
Every byte is read through glpipe.formats.inputs (regular files only, FIFOs refused
unopened), including a .gltf's external buffers and images; every glTF image is read and
decoded first (one that cannot be is a MeshError, not a texture dropped), and a PLY file's
rows are checked first (glpipe.formats.plycheck: indices, truncation, finite positions).

What is kept
------------
* positions and faces; STL's triangle soup is welded by trimesh (``process=True``), so
  smooth normals and closedness work across its triangles;
* normals: the file's vertex normals where it has them (PLY nx/ny/nz, glTF NORMAL) and
  neither ``smooth`` nor ``crease_angle`` is given; otherwise computed as the OBJ loader
  computes them (``glpipe.formats.objfile.compute_normals``; smooth by default);
* texture coordinates (trimesh turns glTF's top-left origin into OBJ's bottom-left);
* per-vertex colours (PLY red/green/blue and alpha, glTF COLOR_0, OFF's) as ``Mesh.colors``,
  8-bit values divided by 255; an alpha other than 255 somewhere is kept (RGBA colours,
  whose alpha a blended or cut-out object uses: docs/blending.md);
* face colours (``visual.face_colors``: PLY face red/green/blue/alpha, OFF's), flat per face:
  each triangle gets three corners of its own with its face's colour in ``Mesh.colors``
  (the normals stay shared, so smooth shading stays smooth), alpha as for vertex colours;
* the material and base-colour texture as ``Mesh.material`` / ``Mesh.textures``, which
  an ``Object`` given no material / textures draws with (``load_mesh_file`` also returns
  them in each MeshPart).

glTF materials (metallic-roughness) onto the 9 coefficients
-----------------------------------------------------------
base colour b (baseColorFactor, which trimesh stores as 8-bit), metallic m, roughness r
(glTF defaults 1 and 1):

* diffuse  rho_d = b * (1 - m)        (metals have no diffuse reflection)
* ambient  rho_a = rho_d              (as the lecture's materials: ambient = diffuse)
* specular rho_s = 0.04 * (1 - m) + b * m   (the reflectance at normal incidence, F0)
* shininess f = 2 / alpha^2 - 2, alpha = r^2, at least 1 (the Blinn-Phong exponent whose
  highlight matches a Beckmann lobe of that width, Walter et al. 2007)
* emission = emissiveFactor;
* opacity = baseColorFactor's alpha (8-bit, as trimesh keeps the factor: within 1/510 of the
  file's value); the base-colour texture's alpha and COLOR_0's multiply it as they multiply
  the colour (a blended or cut-out object's alpha: docs/blending.md);
* alphaMode (``MeshPart.blend`` / ``alpha_cutoff``, ``alpha_mode_from_trimesh``): OPAQUE ->
  an opaque object (the alpha unused), MASK -> alpha_cutoff = alphaCutoff (default 0.5),
  BLEND -> blend "alpha".

The baseColorTexture is kept as the "diffuse" and "ambient" textures (they multiply rho_d
and rho_a), texel = value / 255 like every glpipe image texture (no sRGB decoding). The
metallic-roughness, normal, occlusion and emissive textures are not used. With vertex
colours the colours times b * (1 - m) stand for rho_a and rho_d (glTF multiplies COLOR_0
by the base colour). Other trimesh materials (SimpleMaterial, from an OBJ or MTL read by
trimesh) map Ka, Kd, Ks / 255 and the glossiness as the Phong exponent.
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from glpipe.errors import MeshError
from glpipe.formats.inputs import check_regular, read_bytes
from glpipe.scene.model import Material, Mesh, Texture

__all__ = ["MESH_FORMATS", "MeshPart", "load_mesh_file", "mesh_from_trimesh", "material_from_trimesh",
           "alpha_mode_from_trimesh",
           "is_mesh_file", "require_trimesh"]

# read through trimesh (OBJ has glpipe's own loader, glpipe.formats.objfile)
MESH_FORMATS = (".ply", ".stl", ".off", ".glb", ".gltf")
INSTALL_HINT = "pip install 'glpipe[formats]'"


def is_mesh_file(name) -> bool:
    """Whether ``name`` ends in one of MESH_FORMATS (any case)."""
    return isinstance(name, (str, os.PathLike)) and str(name).lower().endswith(MESH_FORMATS)


def require_trimesh(what: str = "reading PLY, STL, OFF and glTF/GLB meshes"):
    """The trimesh module, or a MeshError saying how to install it."""
    try:
        import trimesh
    except ImportError:
        raise MeshError(f"{what} needs trimesh, which is not installed; install it with "
                        f"{INSTALL_HINT}") from None
    return trimesh


@dataclass(frozen=True, eq=False)
class MeshPart:
    """One geometry of a mesh file: its Mesh, its material (None: the file gives none;
    use the scene's), its textures (Texture objects, empty if none), and the blend and
    alpha_cutoff its material's glTF ``alphaMode`` asks of the Object drawing it
    (``alpha_mode_from_trimesh``): ``Object(part.mesh, blend=part.blend,
    alpha_cutoff=part.alpha_cutoff)``, as a scene file's ``mesh = "file.glb"`` does."""

    mesh: Mesh
    material: Material | None = None
    textures: tuple = ()
    blend: str = "opaque"
    alpha_cutoff: float = 0.0


def _resolver_class(trimesh):
    class CheckedResolver(trimesh.resolvers.Resolver):
        """A .gltf's external buffers and images, read through glpipe.formats.inputs and
        only from the file's folder or below."""

        def __init__(self, folder: Path):
            self.folder = folder.resolve()

        def get(self, name, what="glTF resource"):
            path = (self.folder / str(name).strip()).resolve()
            if not path.is_relative_to(self.folder):
                raise MeshError(f"{path}: a glTF file may refer only to files in its own folder "
                                f"({self.folder}) or below; move the file there")
            return read_bytes(path, what, MeshError)

        def namespaced(self, namespace):
            return CheckedResolver(self.folder / namespace)

        def keys(self):
            return iter(())

        def write(self, name, data):
            raise MeshError("glpipe reads mesh files; it writes nothing next to them")

    return CheckedResolver


def load_mesh_file(path, smooth: bool | None = None, crease_angle: float | None = None,
                   closed: bool | None = None) -> list[MeshPart]:
    """Read a PLY, STL, OFF, glTF or GLB file (see the module docstring)."""
    p = Path(os.fspath(path))
    ext = p.suffix.lower()
    if ext not in MESH_FORMATS:
        raise MeshError(f"{p}: not a mesh format read through trimesh ({', '.join(MESH_FORMATS)}); "
                        "OBJ files are read by glpipe.formats.objfile.load_obj")
    trimesh = require_trimesh(f"reading {p.name}")
    check_regular(p, "mesh file", MeshError)
    data = read_bytes(p, "mesh file", MeshError)
    if ext == ".ply":
        from glpipe.formats.plycheck import check_ply
        check_ply(data, p.absolute())       # what trimesh would let through (issue 22.4)
    elif ext == ".stl":
        from glpipe.formats.stlcheck import check_stl
        check_stl(data, p.absolute())       # a wrong triangle count sends trimesh astray (issue 22.13)
    resolver = _resolver_class(trimesh)(p.absolute().parent)
    if ext in (".gltf", ".glb"):
        _check_gltf_images(data, ext, p.absolute(), resolver)
    try:
        scene = trimesh.load(io.BytesIO(data), file_type=ext[1:], force="scene", resolver=resolver)
    except MeshError:
        raise
    except Exception as e:      # trimesh raises many types for a corrupt file
        raise MeshError(f"{p.absolute()}: trimesh cannot read this {ext[1:].upper()} file: "
                        f"{type(e).__name__}: {e}") from None
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        tm = scene.geometry.get(geometry_name)
        if not isinstance(tm, trimesh.Trimesh) or not len(tm.faces):
            continue                     # points and lines draw nothing here
        if not np.allclose(transform, np.eye(4)):
            tm = tm.copy()
            tm.apply_transform(transform)
        label = p.stem if len(scene.graph.nodes_geometry) == 1 else f"{p.stem}[{node}]"
        # the textures' source is the file they came from (what `glpipe watch` follows)
        mesh = mesh_from_trimesh(tm, smooth=smooth, crease_angle=crease_angle, closed=closed,
                                 name=label, source=str(p.resolve()))
        object.__setattr__(mesh, "source", str(p.resolve()))
        blend, cutoff = alpha_mode_from_trimesh(getattr(tm.visual, "material", None), p.absolute())
        parts.append(MeshPart(mesh, mesh.material, mesh.textures, blend=blend, alpha_cutoff=cutoff))
    if not parts:
        raise MeshError(f"{p.absolute()}: no triangles; a mesh file needs faces (point clouds and "
                        "lines are not drawn)")
    return parts


def _gltf_json(data: bytes, ext: str):
    """(the glTF document, a GLB's binary chunk or None); (None, None) if it cannot be read
    (trimesh then reports the file)."""
    import json
    import struct
    binary = None
    try:
        if ext == ".glb":
            if len(data) < 20 or data[:4] != b"glTF":
                return None, None
            length, kind = struct.unpack_from("<I4s", data, 12)
            if kind != b"JSON":
                return None, None
            text = data[20:20 + length]
            rest = 20 + length
            if len(data) >= rest + 8:
                blen, bkind = struct.unpack_from("<I4s", data, rest)
                if bkind == b"BIN\0":
                    binary = data[rest + 8:rest + 8 + blen]
        else:
            text = data
        doc = json.loads(text.decode("utf-8"))
    except (ValueError, struct.error):
        return None, None
    return (doc, binary) if isinstance(doc, dict) else (None, None)


def _check_gltf_images(data: bytes, ext: str, path: Path, resolver) -> None:
    """Every image of a glTF file read and decoded before trimesh loads it: trimesh drops an
    image it cannot read and the model renders untextured (issue 22.3). A missing file, one
    outside the model's folder, a FIFO or bytes that are not an image are a MeshError naming
    the image and the file."""
    import base64
    import binascii
    from urllib.parse import unquote
    doc, binary = _gltf_json(data, ext)
    images = doc.get("images") if doc else None
    if not isinstance(images, list):
        return
    # the images a texture uses (its core "source"; one reached only through an extension,
    # such as a KTX2 image beside a PNG fallback, is the extension's business)
    textures = doc.get("textures")
    used = {t.get("source") for t in (textures if isinstance(textures, list) else ())
            if isinstance(t, dict) and isinstance(t.get("source"), int)}
    from PIL import Image
    for i, image in enumerate(images):
        if not isinstance(image, dict) or i not in used:
            continue
        uri = image.get("uri")
        fix = ("give the image as a PNG or JPEG file beside the model, or remove the texture "
               "that uses it")
        if isinstance(uri, str):
            name = f"image {i} ({uri if len(uri) < 60 else uri[:57] + '...'})"
            if uri.startswith("data:"):
                try:
                    blob = base64.b64decode(uri.partition(",")[2], validate=True)
                except (binascii.Error, ValueError):
                    raise MeshError(f"{path}: glTF {name}: the data URI is not valid base64; "
                                    f"{fix}") from None
            else:
                try:
                    blob = resolver.get(unquote(uri), "glTF image")
                except MeshError as e:
                    raise MeshError(f"{path}: glTF {name}: {e}") from None
        elif isinstance(image.get("bufferView"), int):
            name = f"image {i} (buffer view {image['bufferView']})"
            blob = _buffer_view(doc, image["bufferView"], binary, resolver)
            if blob is None:
                continue                  # a broken buffer is trimesh's to report
        else:
            continue
        try:
            with Image.open(io.BytesIO(blob)) as im:
                im.load()
        except Exception as e:            # PIL raises many types for bytes that are no image
            why = ("its bytes are in no image format PIL knows" if isinstance(e, Image.UnidentifiedImageError)
                   else f"{type(e).__name__}: {e}")
            raise MeshError(f"{path}: glTF {name} is not an image glpipe can read ({why}); "
                            f"{fix}") from None


def _buffer_view(doc, index, binary, resolver):
    """The bytes of a glTF buffer view, or None where the document does not lead to them."""
    try:
        view = doc["bufferViews"][index]
        buffer = doc["buffers"][view["buffer"]]
        if "uri" not in buffer:
            blob = binary
        elif str(buffer["uri"]).startswith("data:"):
            import base64
            blob = base64.b64decode(str(buffer["uri"]).partition(",")[2])
        else:
            from urllib.parse import unquote
            blob = resolver.get(unquote(buffer["uri"]))
        start = int(view.get("byteOffset", 0))
        return None if blob is None else blob[start:start + int(view["byteLength"])]
    except (KeyError, IndexError, TypeError, ValueError, MeshError):
        return None


def _file_normals(tm) -> bool:
    # trimesh keeps normals read from the file in its cache; it computes them only when asked
    cache = getattr(tm, "_cache", None)
    try:
        return cache is not None and "vertex_normals" in cache
    except TypeError:
        return False


def mesh_from_trimesh(tm, smooth: bool | None = None, crease_angle: float | None = None,
                      closed: bool | None = None, name: str | None = None,
                      source: str | None = None) -> Mesh:
    """A ``trimesh.Trimesh`` as a Mesh (see the module docstring for what is kept), with the
    trimesh material as ``Mesh.material`` and its base-colour texture as ``Mesh.textures``
    (what an Object that gives none draws with); ``source`` names those textures."""
    trimesh = require_trimesh("Mesh.from_trimesh")
    if not isinstance(tm, trimesh.Trimesh):
        raise MeshError(f"Mesh.from_trimesh needs a trimesh.Trimesh, got {type(tm).__name__} "
                        "(for a trimesh.Scene, use glpipe.formats.meshes.load_mesh_file or "
                        "scene.to_geometry())")
    name = name or (tm.metadata.get("name") if isinstance(tm.metadata, dict) else None) or "mesh"
    normals = None
    if smooth is None and crease_angle is None and _file_normals(tm):
        normals = np.asarray(tm.vertex_normals, np.float64)
    visual = tm.visual
    kind = getattr(visual, "kind", None)
    uv = getattr(visual, "uv", None) if kind == "texture" else None
    if uv is not None and len(uv) != len(tm.vertices):
        uv = None
    colors = face_colors = None
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors)
    elif kind == "face":
        face_colors = np.asarray(visual.face_colors)
    elif kind == "texture":
        attr = getattr(visual, "vertex_attributes", None) or {}
        if "color" in attr and len(attr["color"]) == len(tm.vertices):
            colors = np.asarray(attr["color"])
    from glpipe.scene.model import vertex_colors
    factor = _pbr_diffuse(getattr(visual, "material", None))
    if colors is not None:
        colors = vertex_colors(colors, len(tm.vertices), f"mesh {name!r}")
        if factor is not None:
            colors = colors.copy()
            colors[:, :3] = (colors[:, :3] * factor).astype(np.float32)
    material, textures = material_from_trimesh(getattr(visual, "material", None), source or name)
    if textures and uv is None:
        textures = ()               # a texture without coordinates cannot be looked up
    mesh = Mesh.from_arrays(np.asarray(tm.vertices), np.asarray(tm.faces), normals=normals,
                            texcoords=None if uv is None else np.asarray(uv, np.float64),
                            colors=colors, smooth=True if smooth is None else smooth,
                            crease_angle=crease_angle, closed=closed, name=name)
    if face_colors is not None:
        # flat per face: each triangle gets corners of its own carrying its face's colour
        # (the normals, shared across faces as before, keep smooth shading smooth)
        rgb = vertex_colors(face_colors, len(tm.faces), f"mesh {name!r} face colours")
        n = len(mesh.face_positions)
        mesh = Mesh(mesh.positions[mesh.face_positions.reshape(-1)], mesh.normals,
                    np.arange(3 * n, dtype=np.int32).reshape(n, 3), mesh.face_normals,
                    mesh.texcoords, mesh.face_texcoords, closed=mesh.closed, name=name,
                    colors=np.repeat(rgb, 3, axis=0))
    if material is not None or textures:
        object.__setattr__(mesh, "material", material)
        object.__setattr__(mesh, "textures", tuple(textures))
    return mesh


def _pbr(material):
    """(base colour rgb, metallic, roughness) of a trimesh PBRMaterial, glTF defaults filled."""
    base = material.baseColorFactor
    if base is None:
        rgb = np.ones(3)
    else:
        base = np.asarray(base)
        rgb = base[:3] / 255.0 if base.dtype.kind in "iu" else base[:3].astype(np.float64)
    m = 1.0 if material.metallicFactor is None else float(material.metallicFactor)
    r = 1.0 if material.roughnessFactor is None else float(material.roughnessFactor)
    return rgb, min(max(m, 0.0), 1.0), min(max(r, 0.0), 1.0)


def alpha_mode_from_trimesh(material, where="mesh") -> tuple[str, float]:
    """(blend, alpha_cutoff) of an Object drawn with a glTF material (trimesh's PBRMaterial keeps
    ``alphaMode`` and ``alphaCutoff``): OPAQUE (the default) -> ("opaque", 0); MASK ->
    ("opaque", alphaCutoff, default 0.5): a cut-out; BLEND -> ("alpha", 0). Any other material
    is opaque. ``where`` names the file in the error for a cutoff outside [0, 1]."""
    import trimesh
    if not isinstance(material, trimesh.visual.material.PBRMaterial):
        return "opaque", 0.0
    mode = material.alphaMode or "OPAQUE"
    if mode == "BLEND":
        return "alpha", 0.0
    if mode == "MASK":
        cutoff = 0.5 if material.alphaCutoff is None else float(material.alphaCutoff)
        if not 0.0 <= cutoff <= 1.0:
            raise MeshError(f"{where}: glTF material {material.name!r}: alphaCutoff {cutoff} is outside "
                            "[0, 1]; an alpha cutoff compares with alpha values")
        return "opaque", cutoff
    return "opaque", 0.0


def _pbr_opacity(material) -> float:
    """baseColorFactor's alpha (1 without one), to 1/255 as trimesh stores the factor (8-bit),
    like its colour."""
    base = material.baseColorFactor
    if base is None:
        return 1.0
    base = np.asarray(base)
    if len(base) < 4:
        return 1.0
    return float(base[3] / 255.0) if base.dtype.kind in "iu" else float(np.clip(base[3], 0.0, 1.0))


def _pbr_diffuse(material):
    import trimesh
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        rgb, m, _ = _pbr(material)
        return rgb * (1.0 - m)
    return None


def material_from_trimesh(material, source: str = "mesh"):
    """(Material or None, textures) for a trimesh material (see the module docstring);
    ``source`` names the textures (the file they were read from)."""
    import trimesh
    from glpipe.formats.textures import texels_from_pil
    mat_mod = trimesh.visual.material
    if isinstance(material, mat_mod.PBRMaterial):
        rgb, m, r = _pbr(material)
        diffuse = rgb * (1.0 - m)
        specular = 0.04 * (1.0 - m) + rgb * m
        alpha = r * r
        shininess = max(2.0 / alpha ** 2 - 2.0, 1.0) if alpha > 0 else 1024.0
        emission = (np.zeros(3) if material.emissiveFactor is None
                    else np.clip(np.asarray(material.emissiveFactor, np.float64)[:3], 0, None))
        mat = Material(ambient=tuple(diffuse), diffuse=tuple(diffuse), specular=tuple(specular),
                       shininess=min(shininess, 1024.0), emission=tuple(emission),
                       opacity=_pbr_opacity(material))
        image = material.baseColorTexture
    elif isinstance(material, mat_mod.SimpleMaterial):
        def c(v):
            v = np.asarray(v)
            return tuple((v[:3] / 255.0) if v.dtype.kind in "iu" else v[:3].astype(np.float64))
        mat = Material(ambient=c(material.ambient), diffuse=c(material.diffuse),
                       specular=c(material.specular), shininess=float(material.glossiness or 1.0))
        image = material.image
    else:
        return None, ()
    textures = ()
    if image is not None:
        texels = texels_from_pil(image)
        textures = (Texture(source=source, image=texels, use="diffuse"),
                    Texture(source=source, image=texels, use="ambient"))
    return mat, textures
