# The documentation site: `bash scripts/docs.sh` builds it with `mkdocs build --strict`
# (into site/, git-ignored). Add a page by putting it in docs/ and naming it in `nav` below;
# a page that is not in `nav` still builds and appears under "More" (scripts/mkdocs_hooks.py),
# so a new page never breaks the strict build.
site_name: glpipe
site_description: >-
  The classic graphics pipeline as GLSL on headless OpenGL, beside a pure-NumPy reference
  renderer that reproduces the driver pixel by pixel.
docs_dir: docs
site_dir: site

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null        # glpipe's docstrings are prose, not Google/NumPy sections
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

hooks:
  - scripts/mkdocs_hooks.py

validation:
  nav:
    omitted_files: info       # pages not in nav go under "More" (scripts/mkdocs_hooks.py)
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Tutorial:
      - Your first render: tutorial/first-render.md
      - Coming from pyrender: tutorial/from-pyrender.md
  - How-to guides:
      - OpenCV cameras and poses: how-to/opencv-cameras.md
      - Cameras on the command line: cli-cameras.md
      - Masks, ids and other passes: how-to/passes.md
      - Meshes from arrays and files: how-to/meshes.md
      - Anti-aliasing: how-to/anti-aliasing.md
      - Many views: how-to/many-views.md
      - The render API, passes and MSAA depth: rendering-api.md
      - Many machines with Dask: distributed.md
      - Golden images in pytest: how-to/goldens.md
      - One golden for every driver: how-to/one-golden-every-driver.md
      - Shader experiments and the probe: how-to/shader-experiments.md
      - Backends and devices: how-to/backends-and-devices.md
  - Reference:
      - Python API: reference/python-api.md
      - Command line: reference/command-line.md
      - Command-line options (generated): reference/cli.md
      - Scene files: reference/scene-files.md
      - Scene file keys (generated): scene-format.md
      - Repository layout: reference/layout.md
      - Writing these docs: reference/writing-docs.md
  - Explanation:
      - How the reference matches the driver: explanation/reference-matches-driver.md
      - Conformance mode: explanation/conformance.md
      - The CPU model of the shaders: explanation/cpu-model.md
      - piglit's shader tests: explanation/piglit.md
      - The lighting model: explanation/lighting.md
      - Textures: explanation/textures.md
      - Mipmapped textures: mipmaps.md
      - Blending and transparency: blending.md
      - The CPU model's front end and Mesa's: glsl-front-end.md
      - Constant folding and reassociation as Mesa's compiler does them: cpu-model-mesa-compiler.md
      - The built-ins, bit for bit: glsl-builtins.md
      - One reference frame on several processes: reference-processes.md
      - Performance and benchmarks: explanation/performance.md
      - Robustness: explanation/robustness.md
