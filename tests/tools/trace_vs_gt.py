#!/usr/bin/env python3
"""Follows a pose-free run frame by frame against a scan's ground truth.

    fmov reconstruct SCAN --out OUT --trace-poses trace.jsonl
    python3 tests/tools/trace_vs_gt.py trace.jsonl SCAN OUT

One row per line of the trace (after each frame joined progressive training):
- step_err: how far the newest frame's rotation from the frame before it is from the ground
  truth's (degrees; the ground truth turns `gt_step`);
- from_first: the same for the rotation from the first frame (the drift so far);
- moved: the frames whose pose this frame's training moved by more than 1 degree, and by how much
  (the shared Pose MLP lets a new frame pull the ones before it).

Virtual poses are turned into real ones approximately, by the rotation that takes the optical axis
to the crop centre's ray (exact for `camera: exact`, within a degree or so for the paper's crop),
which is enough to see a run lose track (steps tens of degrees off). Needs numpy.
"""

import json
import sys

import numpy as np


def axis_to(d):
    """The smallest rotation taking +z to the unit vector d."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, d)
    s = np.linalg.norm(v)
    if s < 1e-12:
        return np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k * ((1 - d @ z) / s**2)


def degrees(r):
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def turn(a, b):
    """Camera-frame rotation from pose a to pose b (independent of the object's own frame)."""
    return b @ a.T


def main(trace_path, scan, out):
    gt = [np.array(m)[:3, :3] for m in json.load(open(f"{scan}/gt/poses.json"))["object_to_camera"]]
    camera = json.load(open(f"{scan}/camera.json"))
    views = {}
    for frame in json.load(open(f"{out}/virtual_poses.json"))["frames"]:
        crop = frame["camera"].get("crop")
        if crop is None:
            continue
        cx, cy = crop["centre"]
        d = np.array([(cx - camera["cx"]) / camera["fx"], (cy - camera["cy"]) / camera["fy"], 1.0])
        views[frame["frame"]] = axis_to(d / np.linalg.norm(d))
    before = None
    for line in open(trace_path):
        entry = json.loads(line)
        poses = {
            f: views.get(f, np.eye(3)) @ np.array(r).reshape(3, 3, order="F") for f, r, _ in entry["poses"]
        }
        frames = sorted(poses)
        # The frame this line added (frames join in order, or, before the frame training started
        # on, backwards after the end), and its nearest neighbour in time already there.
        joined = [f for f in frames if before is None or f not in before]
        new, first = (joined or frames)[-1], frames[0]
        others = [f for f in frames if f != new]
        prev = min(others, key=lambda f: abs(f - new)) if others else new
        step_err = degrees(turn(poses[prev], poses[new]).T @ turn(gt[prev], gt[new]))
        from_first = degrees(turn(poses[first], poses[new]).T @ turn(gt[first], gt[new]))
        moved = []
        if before is not None:
            moved = [(f, degrees(before[f].T @ poses[f])) for f in frames if f in before]
            moved = [f"{f}:{m:.0f}" for f, m in moved if m > 1.0]
        print(
            f"added {entry['added']:4d}  frame {new:4d}  gt_step {degrees(turn(gt[prev], gt[new])):5.1f}  "
            f"step_err {step_err:5.1f}  from_first {from_first:6.1f}  moved {','.join(moved[-10:])}"
        )
        before = poses


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(*sys.argv[1:])
