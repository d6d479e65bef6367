"""Render hand poses on an object to a PNG with matplotlib (two viewpoints side by side).

``python -m dhagrasp_warp.render --out grasp.png`` draws the demo bottle with a right hand in a
default pose (palm facing the object from about 5 cm) and its mirror image, the left hand, across
the bottle's symmetry plane. ``--object`` takes a demo code or a mesh path, ``--pose-npz`` a grasp
file (``right_pose``, optional ``left_pose``, ``scale``) and ``--index`` the grasp to draw.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

PART_COLOURS = ("#4c72b0", "#55a868", "#8172b2", "#64b5cd", "#937860", "#8c8c8c")
HAND_COLOURS = {"right": "#e08a3c", "left": "#d0508f"}
PALM_NORMAL = np.array([0.0, -1.0, 0.0])
"""Outward normal of the palm in the palm frame (fingers flex towards it; fingers along +z)."""
PALM_CENTRE = np.array([0.01, -0.011, 0.07])
"""A point on the palm's inner surface in the palm frame (m): where the default pose aims."""


def _numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _shaded(triangles: np.ndarray, colours: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Headlight shading: ambient plus two-sided diffuse from the viewing direction."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = 0.35 + 0.65 * np.abs(n @ view)[:, None]
    return np.concatenate([colours[:, :3] * light, np.ones((len(n), 1))], axis=1)


def render_grasp(obj, hands, path, title=None, size=(1400, 700),
                 views=((25.0, -60.0), (15.0, 120.0))) -> str:
    """Draw ``obj`` (at its physical size, ``vertices * obj.scale``) with ``hands``, a list of
    ``(ShadowHand, pose (31,) tensor)`` whose poses are in that physical object frame, to a
    ``size`` = (width, height) pixel PNG at ``path``. Object faces are coloured by part, each
    hand by its side. Returns ``path``."""
    import trimesh
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure  # no pyplot: savefig renders with Agg
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    # split big triangles: matplotlib sorts whole polygons by depth (painter's algorithm)
    vertices = obj.vertices * obj.scale
    max_edge = 0.03 * np.ptp(vertices, axis=0).max()
    vertices, faces, parent = trimesh.remesh.subdivide_to_size(vertices, obj.faces, max_edge,
                                                               return_index=True)
    triangles = [vertices[faces]]
    if obj.face_part is not None:
        part_colours = [PART_COLOURS[i % len(PART_COLOURS)] for i in range(len(obj.part_names))]
        colours = [np.array([to_rgba(c) for c in part_colours])[obj.face_part[parent]]]
        legend = [Patch(color=c, label=name) for c, name in zip(part_colours, obj.part_names)]
    else:
        colours = [np.tile(to_rgba("#8c8c8c"), (len(faces), 1))]
        legend = [Patch(color="#8c8c8c", label=obj.code)]
    for hand, pose in hands:
        verts, faces = hand.mesh(pose.reshape(1, -1))
        triangles.append(_numpy(verts)[0][_numpy(faces)])
        colours.append(np.tile(to_rgba(HAND_COLOURS[hand.side]), (len(triangles[-1]), 1)))
        legend.append(Patch(color=HAND_COLOURS[hand.side], label=f"{hand.side} hand"))
    triangles, colours = np.concatenate(triangles), np.concatenate(colours)

    points = triangles.reshape(-1, 3)
    centre = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = 0.5 * np.ptp(points, axis=0).max()
    dpi = 100
    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        e, a = np.radians(elev), np.radians(azim)
        view = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        shaded = _shaded(triangles, colours, view)
        ax.add_collection3d(Poly3DCollection(triangles, facecolors=shaded, edgecolors=shaded,
                                             linewidths=0.2))  # edges hide seams
        for axis, set_lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            set_lim(centre[axis] - half, centre[axis] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), frameon=False)
    fig.suptitle(title or obj.code)
    fig.subplots_adjust(left=0, right=1, bottom=0.06, top=0.93, wspace=0)
    fig.savefig(path, dpi=dpi)
    return str(path)


def default_pose(obj, hand, axis: int = 0, gap: float = 0.05):
    """A right-hand pose (31,) with the palm facing ``obj`` (physical size) from ``gap`` metres
    on its +``axis`` side, fingers slightly flexed and along the object's longest other axis."""
    import torch

    from .hand import JOINT_NAMES
    from .rotation import matrix_to_rot6d

    vertices = obj.vertices * obj.scale
    centre = 0.5 * (vertices.max(axis=0) + vertices.min(axis=0))
    normal = np.eye(3)[axis]
    others = [i for i in range(3) if i != axis]
    fingers = np.eye(3)[max(others, key=lambda i: np.ptp(vertices[:, i]))]
    # palm frame y -> normal (so the palm normal, -y, faces the object), z -> fingers
    rotation = np.stack([np.cross(normal, fingers), normal, fingers], axis=1)
    reach = vertices[:, axis].max() - centre[axis] + gap
    t = centre + reach * normal - rotation @ PALM_CENTRE
    flex = {"J2": 0.3, "J1": 0.3, "J0": 0.2}  # the four fingers' J2/J1/J0; thumb and J3/J4 at 0
    theta = [flex.get(name[-2:], 0.0) if not name.startswith("robot0:TH") else 0.0
             for name in JOINT_NAMES]
    r6 = matrix_to_rot6d(torch.as_tensor(rotation, dtype=torch.float64)[None])[0]
    pose = torch.cat([torch.as_tensor(t), r6, torch.as_tensor(theta, dtype=torch.float64)])
    return hand.clamp_joints(pose.to(hand.joint_lower))


def render_command(object_name: str, out, pose_npz=None, index: int = 0, seed: int = 0,
                   title=None, any_size: bool = True) -> str:
    """Load the object (a demo code or a mesh path) and the poses of grasp ``index`` of
    ``pose_npz`` (or the default right hand and its mirrored left hand), render to ``out``.
    Unless ``any_size``, an object outside the hands' size range is refused
    (objects.check_object_size)."""
    import torch

    from .demo import SYMMETRY_AXIS, demo_object
    from .hand import ShadowHand, mirror_pose
    from .objects import check_object_size, load_object

    if object_name.startswith("demo-"):
        obj = demo_object(object_name, seed=seed)
    else:
        obj = load_object(object_name)
    right, left = ShadowHand(side="right"), ShadowHand(side="left")
    if pose_npz is None:
        check_object_size(obj, any_size=any_size)
        axis = SYMMETRY_AXIS.get(obj.category, 0)
        pose = default_pose(obj, right, axis)
        centre = 0.5 * (obj.vertices.max(axis=0) + obj.vertices.min(axis=0)) * obj.scale
        hands = [(right, pose), (left, mirror_pose(pose, np.eye(3)[axis], centre))]
    else:
        from .dataset import load_grasps

        grasps = load_grasps(pose_npz)
        n = len(grasps["right_pose"])
        if not 0 <= index < n:
            raise ValueError(f"{pose_npz}: grasp index {index} out of range (it holds {n} grasps)")
        obj = replace(obj, scale=float(grasps["scale"][index]))
        check_object_size(obj, any_size=any_size)
        dtype = right.joint_lower.dtype
        hands = [(hand, torch.as_tensor(grasps[key][index], dtype=dtype))
                 for hand, key in ((right, "right_pose"), (left, "left_pose")) if key in grasps]
    return render_grasp(obj, hands, out, title=title)


PROG = "python -m dhagrasp_warp.render"


def build_parser() -> argparse.ArgumentParser:
    from . import cli

    parser = cli.ArgumentParser(prog=PROG, description=__doc__)
    parser.add_argument("--object", default="demo-bottle-000",
                        help="a demo code (demo-<category>-<variant>), a mesh file or a "
                             "DexGraspNet meshdata folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demo set")
    parser.add_argument("--pose-npz", help="grasp file with right_pose (N, 31) [, left_pose, scale]")
    parser.add_argument("--index", type=cli.non_negative_int, default=0, help="which grasp of --pose-npz (0: the first)")
    parser.add_argument("--out", required=True, help="output PNG")
    parser.add_argument("--title", help="figure title (default: the object code)")
    cli.add_any_size(parser)
    return parser


def _main(argv=None) -> int:
    from . import cli

    args = build_parser().parse_args(argv)
    cli.start(args)
    cli.check_out_file(args.out)
    if args.pose_npz is not None:
        cli.check_in_path(args.pose_npz, "--pose-npz", "file")
    if not args.object.startswith("demo-"):
        cli.check_in_path(args.object, "--object")
    print(render_command(args.object, args.out, pose_npz=args.pose_npz, index=args.index,
                         seed=args.seed, title=args.title, any_size=args.any_size))
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.render``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())
