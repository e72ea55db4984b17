"""The scene-file reference page, generated from the loader's own definitions.

    python -m glpipe.formats.schema_doc > docs/scene-format.md

tests/test_docs.py fails when the committed page differs from what this prints, so
the documentation cannot drift from what the loader accepts.
"""
from __future__ import annotations

from glpipe.formats.scenefile import REQUIRED, SCHEMA

_TITLES = {
    "scene": "Top level",
    "camera": "`[camera]`",
    "lights": "`[[lights]]`",
    "materials": "`[materials.NAME]` and inline `material = {...}`",
    "objects": "`[[objects]]`",
    "textures": "`[[objects.textures]]`",
}


def _default(value) -> str:
    if value is REQUIRED:
        return "**required**"
    if value is None:
        return "not set"
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def schema_markdown() -> str:
    lines = ["# Scene file reference", "",
             "Generated from `glpipe.formats.scenefile.SCHEMA` by `python -m glpipe.formats.schema_doc`; "
             "do not edit by hand.", "",
             "Unknown keys are errors (with a \"did you mean\" suggestion); every error names "
             "the file and the key path, e.g. `objects[2].material.diffuse`.", ""]
    for section, keys in SCHEMA.items():
        if section in _TITLES:
            title = _TITLES[section]
        elif section == "mesh_params.obj":
            title = "`[objects.mesh_params]` for `mesh = \"model.obj\"`"
        elif section == "mesh_params.file":
            title = ("`[objects.mesh_params]` for `mesh = \"model.ply\"` (and .stl, .off, .glb, "
                     ".gltf)")
        else:
            title = f"`[objects.mesh_params]` for `mesh = \"{section.split('.', 1)[1]}\"`"
        lines += [f"## {title}", "", "| key | value | default | meaning |", "|---|---|---|---|"]
        for key, (kind, default, doc) in keys.items():
            kind_s = str(kind).replace("|", "\\|")
            lines.append(f"| `{key}` | {kind_s} | {_default(default)} | {doc} |")
        lines.append("")
    from glpipe.scene.procedural import DEFAULTS
    lines += ["## Procedural textures: `params` of `[[objects.textures]]`", "",
              "| source | parameter | default | meaning |", "|---|---|---|---|"]
    for kind, params in DEFAULTS.items():
        for name, (default, doc) in params.items():
            lines.append(f"| `{kind}` | `{name}` | {_default(tuple(default) if isinstance(default, list) else default)} | {doc} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(schema_markdown(), end="")
