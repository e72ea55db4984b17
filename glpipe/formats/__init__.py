"""Files in and out: scene files (TOML), Wavefront OBJ/MTL, texture images, the generated
scene-format page, and the safe ways glpipe opens and writes files."""
