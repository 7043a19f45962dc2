"""Loads a textured mesh with trimesh and prints what it found: texture size, uv count, faces.

Usage: python check_trimesh.py MESH (GLB or OBJ); exits 1 when the mesh has no texture.
"""
import json
import sys

import trimesh

mesh = trimesh.load(sys.argv[1], force="mesh")
visual = mesh.visual
image = None
if visual.kind == "texture":
    material = visual.material
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
summary = {
    "kind": visual.kind,
    "texture": list(image.size) if image is not None else None,
    "uvs": None if getattr(visual, "uv", None) is None else len(visual.uv),
    "faces": len(mesh.faces),
}
print(json.dumps(summary))
sys.exit(0 if image is not None and summary["uvs"] else 1)
