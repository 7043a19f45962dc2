"""Reads an exported COLMAP model with pycolmap and compares its camera centres with fmov's poses.

Usage: python check_colmap.py MODEL_DIR POSES_JSON
Prints a JSON summary; exits 1 when a centre is off by more than 1e-6 of the scene size.
"""
import json
import sys

import numpy as np
import pycolmap

model_dir, poses_path = sys.argv[1], sys.argv[2]
rec = pycolmap.Reconstruction(model_dir)
poses = [p for p in json.load(open(poses_path))["object_to_camera"] if p is not None]
worst = 0.0
for image_id, image in sorted(rec.images.items()):
    T = np.array(poses[image_id - 1])
    centre = -T[:3, :3].T @ T[:3, 3]
    worst = max(worst, float(np.linalg.norm(image.projection_center() - centre)))
scale = max(float(np.linalg.norm(-np.array(p)[:3, :3].T @ np.array(p)[:3, 3])) for p in poses)
# Every observation must reproject onto its 2D point (the model is self-consistent).
reproj = 0.0
camera = next(iter(rec.cameras.values()))
for point in list(rec.points3D.values())[:500]:
    for el in point.track.elements:
        image = rec.images[el.image_id]
        uv = camera.img_from_cam(image.cam_from_world() * point.xyz)
        reproj = max(reproj, float(np.linalg.norm(uv - image.points2D[el.point2D_idx].xy)))
summary = {
    "images": len(rec.images),
    "points": len(rec.points3D),
    "camera_model": str(camera.model.name),
    "max_centre_error": worst,
    "scene_scale": scale,
    "max_reprojection_px": reproj,
}
print(json.dumps(summary))
sys.exit(0 if worst <= 1e-6 * max(scale, 1e-9) and reproj < 1e-3 else 1)
