"""An independent check of a dual-hand dataset's depth promise on the full meshes, in float64 numpy.

    python benchmarks/check_full_mesh.py DATASET [--pairs 10] [--threshold 0.0015]

For the first ``--pairs`` grasps of every object: every visual-mesh vertex of each hand against the
object and against every link mesh of the other hand, and every object vertex against every link of
both hands. A point is inside a closed mesh where its exact generalised winding number exceeds 1/2
(brute force over all triangles, no Warp, no acceleration structure); its depth is its distance to
that mesh's surface (brute-force point-triangle distances). Only points inside the mesh's bounding
box are tested (a point outside it is outside the mesh). Hand link poses come from the hand's forward
kinematics, which tests/test_hand.py checks against MuJoCo. Prints the deepest point per pair and
check and how many pairs exceed the threshold; exit code 1 if any does.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.objects import load_object
from dhagrasp_warp.store.reader import Dataset


def winding_number(p, tris):
    a, b, c = (tris[None, :, i] - p[:, None] for i in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = (a * np.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return (2.0 * np.arctan2(num, den)).sum(-1) / (4.0 * np.pi)


def distance_to_triangles(p, tris):
    a, b, c = (tris[None, :, i] for i in range(3))
    n = np.cross(b - a, c - a)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
    q = p[:, None] - ((p[:, None] - a) * n).sum(-1, keepdims=True) * n
    inside = np.ones(q.shape[:2], dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= (np.cross(v - u, q - u) * n).sum(-1) >= 0.0
    best = np.where(inside, np.linalg.norm(p[:, None] - q, axis=-1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(((p[:, None] - u) * e).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p[:, None] - (u + t[..., None] * e), axis=-1))
    return best.min(1)


def depth_in(points, V, F, chunk: int = 256) -> float:
    """Deepest of ``points`` inside the closed mesh (V, F), 0 if none is inside."""
    lo, hi = V.min(0), V.max(0)
    p = points[((points >= lo) & (points <= hi)).all(1)]
    tris = V[F]
    deepest = 0.0
    for k in range(0, len(p), chunk):
        q = p[k:k + chunk]
        inside = q[winding_number(q, tris) > 0.5]
        if len(inside):
            deepest = max(deepest, float(distance_to_triangles(inside, tris).max()))
    return deepest


def link_meshes(hand: ShadowHand, pose: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    T = hand.link_transforms(torch.as_tensor(pose[None], dtype=torch.float64))[0].numpy()
    return [(V @ T[i, :3, :3].T + T[i, :3, 3], F) for i, (V, F) in enumerate(hand.link_meshes)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("--pairs", type=int, default=10, help="grasps checked per object (default: %(default)s)")
    p.add_argument("--threshold", type=float, default=1.5e-3, help="depth promise in m (default: %(default)s)")
    args = p.parse_args(argv)
    ds = Dataset(args.dataset)
    right, left = ShadowHand("right", dtype=torch.float64), ShadowHand("left", dtype=torch.float64)
    rows, over = [], 0
    print("| object | grasp | hand in object (mm) | hand in other hand (mm) | object in hand (mm) | stored full (mm) |")
    print("|---|---:|---:|---:|---:|---:|")
    for code in ds.codes:
        g = ds.grasps(code)
        obj = load_object(ds.mesh_path(code))
        for i in range(min(args.pairs, len(g["right_pose"]))):
            s = float(g["scale"][i])
            OV, OF = np.asarray(obj.vertices, np.float64) * s, np.asarray(obj.faces)
            R, L = link_meshes(right, g["right_pose"][i].astype(np.float64)), link_meshes(left, g["left_pose"][i].astype(np.float64))
            rv, lv = np.concatenate([V for V, _ in R]), np.concatenate([V for V, _ in L])
            ho = depth_in(np.concatenate([rv, lv]), OV, OF)
            hh = max(max(depth_in(lv, V, F) for V, F in R), max(depth_in(rv, V, F) for V, F in L))
            oh = max(depth_in(OV, V, F) for V, F in R + L)
            stored = max(float(g.get(k, np.zeros(len(g["scale"])))[i]) for k in ("depth_ho_full", "depth_hh_full", "depth_oh_full"))
            bad = max(ho, hh, oh) > args.threshold
            over += bad
            rows.append(max(ho, hh, oh))
            print(f"| {code[:28]} | {i} | {1e3 * ho:.2f} | {1e3 * hh:.2f} | {1e3 * oh:.2f} | {1e3 * stored:.2f} |"
                  + (" over" if bad else ""))
            sys.stdout.flush()
    print(f"{over} of {len(rows)} pairs deeper than {1e3 * args.threshold:g} mm at a mesh vertex; "
          f"deepest {1e3 * max(rows, default=0):.2f} mm")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
