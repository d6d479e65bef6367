"""A batched Newton model of grasp-holding trials: one world per (grasp, gravity direction, friction).

Every world holds the fixed-base right hand, optionally the fixed-base left hand (the mirrored MJCF
of :mod:`.hand_model`), and the object as a free body whose collision geometry is the convex hulls
of its connected components. Worlds may hold different objects (and scales): every world has the same
structure (hands + one free body with H hull shapes, H the most hulls of any object in the model,
see :func:`padded_hulls`), and Newton's MuJoCo solver gives each world its own mesh assets, mass,
centre of mass and inertia. Hand placements, joint targets, friction and gravity differ per world and
are written into the finalised model's arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..pose import JOINTS, ROT6D, TRANSLATION
from .hand_model import actuator_force_limits, finger_joint_names, hand_mjcf

DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
DIRECTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
SOLVERS = ("mujoco", "xpbd", "featherstone")
DRIVE_LIMITS = ("none", "actuator")
JACOBIANS = ("auto", "dense", "sparse")  # the constraint Jacobian; "auto": sparse above 32 dofs in mujoco_warp, 60 in C
# Newton collision groups (a negative group collides with every group but its own, a positive one with its own
# and the negative ones): the hands' geoms all in HAND_GROUP, so no hand collides with itself or with the other
# hand, and each hull of the object its own positive group, so every hand geom collides with every hull and no two
# hulls collide. These are the pairs the MJCF's masks give MuJoCo C (hand geoms contype 1 / conaffinity 0, hulls
# 1 / 1; Newton's MJCF import does not keep those masks), stated so that Newton's mask compiler needs one bit: with
# one group for every shape the two hands collided, and the compiler had to cover hull-hull pairs and gave up for
# worlds of different meshes in more than 12 hull slots.
HAND_GROUP = -1
MIN_FRICTION = 1.01e-5  # just above MuJoCo's mjMINMU (1e-5) in float32: friction 0 is simulated as this


@dataclass
class SimSettings:
    """Protocol settings (BimanGrasp / DexGraspNet, see docs/validation.md)."""

    frame_dt: float = 1.0 / 60.0
    substeps: int = 16  # 1.04 ms steps: at 8 (2.1 ms) grasps starting in contact went unstable at high friction
    duration: float = 2.0
    gravity: float = 9.81
    density: float = 1000.0
    drive_ke: float = 1000.0  # joint position-drive stiffness [N m / rad]
    drive_kd: float = 0.0
    squeeze: float = 0.0  # DexGraspNet's squeeze depth [m] (1e-3 there); 0 keeps the grasp's angles
    drive_limit: str = "none"  # "none" (unbounded drives, the anchors') or "actuator" (robot0's forcerange)
    stored_squeeze: bool = True  # drive to a dataset's right_squeeze / left_squeeze where it has them
    contact_ke: float = 62500.0  # with contact_kd: MuJoCo solref ~ (0.004, 1)
    contact_kd: float = 500.0
    impratio: float = 10.0
    iterations: int = 100  # MuJoCo's defaults: at 20 / 10 the C solver fails to converge on squeezes
    ls_iterations: int = 50
    tolerance: float = 1e-8  # MuJoCo's defaults: the solver's and the line search's early-termination tolerances
    ls_tolerance: float = 0.01
    ccd_iterations: int = 35  # MuJoCo's default: GJK / EPA iterations of the convex-convex contacts
    multiccd: bool = True  # MuJoCo's multi-point convex contacts (up to 4 a pair); False: one a pair, a cheaper search
    jacobian: str = "auto"
    nconmax: int = 256  # contacts per world (multi-point convex contacts: up to 4 per geom pair)
    njmax: int = 1024  # constraint rows per world (3 per elliptic contact, joint limits)
    solver: str = "mujoco"  # "mujoco" (mujoco_warp, MuJoCo contacts) or "xpbd" / "featherstone" (Newton contacts)
    xpbd_iterations: int = 10
    cuda_graph: bool = True  # on CUDA, replay captured steps (turn off if a solver syncs with the host)
    max_translation: float = 0.02  # our verdict: moved less than 2 cm ...
    max_rotation_deg: float = 15.0  # ... and turned less than 15 degrees
    contact_tolerance: float = 1e-3  # anchors' verdict: a hand geom within 1 mm of the object
    contact_gap: float = 2e-3  # contacts are detected this far out (Newton's default, 10 cm, floods MuJoCo)

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; expected one of {SOLVERS}")
        if self.drive_limit not in DRIVE_LIMITS:
            raise ValueError(f"unknown drive limit {self.drive_limit!r}; expected one of {DRIVE_LIMITS}")
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"unknown jacobian {self.jacobian!r}; expected one of {JACOBIANS}")
        for name in ("frame_dt", "duration", "gravity", "density", "contact_ke", "contact_kd", "tolerance",
                     "ls_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SimSettings.{name} must be positive, got {getattr(self, name)}")
        if self.substeps < 1 or self.squeeze < 0:
            raise ValueError(f"SimSettings: substeps must be >= 1 and squeeze >= 0, got {self.substeps}, {self.squeeze}")
        if min(self.iterations, self.ls_iterations, self.ccd_iterations) < 1:
            raise ValueError("SimSettings: iterations, ls_iterations and ccd_iterations must be >= 1, got "
                             f"{self.iterations}, {self.ls_iterations}, {self.ccd_iterations}")

    @property
    def dt(self) -> float:
        return self.frame_dt / self.substeps

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def drive_force_limits(self, side: str = "right") -> np.ndarray | None:
        """(22,) joint drive torque limits [N m] in finger_joint_names order, or None (unbounded)."""
        return actuator_force_limits(side) if self.drive_limit == "actuator" else None


@dataclass
class ObjectGeometry:
    """Convex pieces of an object in physical units (object frame) and its rigid-body inertia."""

    hulls: list[tuple[np.ndarray, np.ndarray]]
    mass: float
    com: np.ndarray
    inertia: np.ndarray  # about the centre of mass


@dataclass
class TrialBatch:
    """One world per row: hand poses (palm frame in the object frame), joint targets, gravity, friction."""

    right_pose: np.ndarray  # (W, 31)
    left_pose: np.ndarray | None  # (W, 31) or None for single-hand grasps
    gravity_dir: np.ndarray  # (W, 3) unit vectors in the object frame
    friction: np.ndarray  # (W,)
    right_target: np.ndarray | None = None  # (W, 22) drive targets; default: the pose's joints
    left_target: np.ndarray | None = None
    object_index: np.ndarray | None = None  # (W,) which object of a geometry list each world holds (None: one object)

    def __post_init__(self):
        if self.right_target is None:
            self.right_target = self.right_pose[:, JOINTS]
        if self.left_pose is not None and self.left_target is None:
            self.left_target = self.left_pose[:, JOINTS]

    @property
    def world_count(self) -> int:
        return len(self.right_pose)

    def slice(self, start: int, stop: int) -> "TrialBatch":
        """Worlds ``start:stop`` as a batch of their own."""
        cut = (lambda a: None if a is None else a[start:stop])
        return TrialBatch(self.right_pose[start:stop], cut(self.left_pose), self.gravity_dir[start:stop],
                          self.friction[start:stop], cut(self.right_target), cut(self.left_target),
                          cut(self.object_index))

    def take(self, index) -> "TrialBatch":
        """The worlds ``index`` (an integer array, repeats allowed) as a batch of their own."""
        cut = (lambda a: None if a is None else a[index])
        return TrialBatch(self.right_pose[index], cut(self.left_pose), self.gravity_dir[index],
                          self.friction[index], cut(self.right_target), cut(self.left_target),
                          cut(self.object_index))

    @property
    def sides(self) -> tuple[str, ...]:
        return ("right",) if self.left_pose is None else ("right", "left")


@wp.kernel
def sticky_overflow_kernel(step_overflow: wp.array(dtype=wp.int32), overflowed: wp.array(dtype=wp.int32)):
    """OR a step's per-world capacity-overflow bits into the batch's (every step of the trial)."""
    w = wp.tid()
    overflowed[w] = overflowed[w] | step_overflow[w]


@wp.kernel
def hand_object_touch_kernel(
    contact_count: wp.array(dtype=wp.int32),
    shape0: wp.array(dtype=wp.int32),
    shape1: wp.array(dtype=wp.int32),
    point0: wp.array(dtype=wp.vec3),
    point1: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    margin0: wp.array(dtype=float),
    margin1: wp.array(dtype=float),
    shape_body: wp.array(dtype=wp.int32),
    shape_world: wp.array(dtype=wp.int32),
    shape_is_object: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.transform),
    tolerance: float,
    touching: wp.array(dtype=wp.int32),
):
    """Flag the world of every hand-object contact whose separation is at most ``tolerance``."""
    i = wp.tid()
    if i >= contact_count[0]:
        return
    a = shape0[i]
    b = shape1[i]
    if a < 0 or b < 0 or shape_is_object[a] == shape_is_object[b]:
        return
    pa = point0[i]
    pb = point1[i]
    if shape_body[a] >= 0:
        pa = wp.transform_point(body_q[shape_body[a]], pa)
    if shape_body[b] >= 0:
        pb = wp.transform_point(body_q[shape_body[b]], pb)
    separation = wp.dot(normal[i], pb - pa) - margin0[i] - margin1[i]
    if separation <= tolerance:
        touching[shape_world[a]] = 1


@wp.kernel
def mujoco_touch_kernel(
    contact_count: wp.array(dtype=wp.int32),
    geom: wp.array(dtype=wp.vec2i),
    world: wp.array(dtype=wp.int32),
    dist: wp.array(dtype=float),
    geom_shape: wp.array2d(dtype=wp.int32),
    shape_is_object: wp.array(dtype=wp.int32),
    tolerance: float,
    touching: wp.array(dtype=wp.int32),
):
    """Flag the world of every MuJoCo hand-object contact (``mujoco_warp`` Data.contact, geom ids mapped to
    Newton shapes per world) whose distance is at most ``tolerance``."""
    i = wp.tid()
    if i >= contact_count[0]:
        return
    w = world[i]
    g = geom[i]
    if g[0] < 0 or g[1] < 0:
        return
    a = geom_shape[w, g[0]]
    b = geom_shape[w, g[1]]
    if a < 0 or b < 0 or shape_is_object[a] == shape_is_object[b]:
        return
    if dist[i] <= tolerance:
        touching[w] = 1


def object_geometry(vertices: np.ndarray, faces: np.ndarray, density: float, name: str = "object") -> ObjectGeometry:
    """Convex hulls of the mesh's connected components, and the mass properties of their union.

    Overlapping components count their overlap twice in the mass; a non-convex component is
    replaced by its hull (decompose such meshes beforehand, e.g. DexGraspNet's coacd pieces).
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=True)
    if len(mesh.faces) == 0:
        raise ValueError(f"{name}: mesh has no faces")
    parts = mesh.split(only_watertight=False) if mesh.body_count > 1 else [mesh]
    hulls = [p.convex_hull for p in parts if len(p.vertices) >= 4]
    hulls = [h for h in hulls if h.volume > 1e-12]
    if not hulls:
        raise ValueError(f"{name}: no component of the mesh encloses a volume")
    masses = np.array([density * h.volume for h in hulls])
    coms = np.array([h.center_mass for h in hulls])
    com = (masses[:, None] * coms).sum(0) / masses.sum()
    inertia = np.zeros((3, 3))
    for m, c, h in zip(masses, coms, hulls):
        d = c - com
        inertia += density * h.moment_inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
    pieces = [(np.asarray(h.vertices), np.asarray(h.faces)) for h in hulls]
    return ObjectGeometry(pieces, float(masses.sum()), com, inertia)


def filler_hull(geometry: ObjectGeometry) -> tuple[np.ndarray, np.ndarray]:
    """A tiny tetrahedron deep inside the object: centred on the deepest interior point (Chebyshev
    centre) of the hull with the largest inscribed ball, of circumradius a fifth of that ball's radius
    (at most 1 mm), so every point of it lies at least 4/5 of the radius inside the hull's surface,
    where no hand geom reaches (hands touch the surface; contacts are found 2 mm out). It fills the
    spare hull slots of objects with fewer hulls than others in a model (:func:`padded_hulls`)."""
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull

    best = (-1.0, None)
    for v, _ in geometry.hulls:
        eq = ConvexHull(np.asarray(v, np.float64)).equations  # n.x + d <= 0 inside, |n| = 1
        # maximise r subject to n.x + r <= -d
        res = linprog(np.r_[0.0, 0.0, 0.0, -1.0], A_ub=np.c_[eq[:, :3], np.ones(len(eq))], b_ub=-eq[:, 3],
                      bounds=[(None, None)] * 3 + [(0.0, None)], method="highs")
        if res.status == 0 and res.x[3] > best[0]:
            best = (float(res.x[3]), res.x[:3])
    radius, centre = best
    if centre is None or radius <= 0:
        raise ValueError("object geometry has no hull with an interior")
    size = min(0.2 * radius, 1e-3)
    tet = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) / np.sqrt(3.0)
    faces = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])  # outward normals
    return centre + size * tet, faces


def padded_hulls(geometry: ObjectGeometry, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The object's hulls followed by ``count - len(hulls)`` copies of its :func:`filler_hull`: the
    same number of hull shapes for every object of a batched model (identical world structure).
    The fillers carry no mass (the body's mass and inertia are the object's own) and sit in the
    same body as the hulls, which MuJoCo never collides with each other."""
    spare = count - len(geometry.hulls)
    if spare < 0:
        raise ValueError(f"cannot pad {len(geometry.hulls)} hulls down to {count}")
    return list(geometry.hulls) + ([filler_hull(geometry)] * spare if spare else [])


def pose_transforms(poses: np.ndarray) -> np.ndarray:
    """(W, 31) poses -> (W, 7) Warp transforms (p, quat xyzw) of the palm frames; rot6d = R's first two columns."""
    import torch

    from ..rotation import matrix_to_quat_xyzw, rot6d_to_matrix

    R = rot6d_to_matrix(torch.from_numpy(np.asarray(poses[:, ROT6D], np.float64))).numpy()
    return np.concatenate([poses[:, TRANSLATION], matrix_to_quat_xyzw(R)], axis=1)


def _hand_builder(side: str, settings: SimSettings):
    import newton
    from newton.solvers import SolverMuJoCo

    b = newton.ModelBuilder()
    SolverMuJoCo.register_custom_attributes(b)
    b.default_shape_cfg.ke = settings.contact_ke
    b.default_shape_cfg.kd = settings.contact_kd
    b.rigid_gap = settings.contact_gap
    b.add_mjcf(str(hand_mjcf(side)), floating=False, parse_visuals=False, enable_self_collisions=False)
    b.shape_collision_group = [HAND_GROUP] * b.shape_count   # see HAND_GROUP
    limits = settings.drive_force_limits(side)
    names = finger_joint_names(side)
    for j in range(b.joint_count):
        if b.joint_type[j] == newton.JointType.REVOLUTE:
            d = b.joint_qd_start[j]
            b.joint_target_mode[d] = int(newton.JointTargetMode.POSITION)
            b.joint_target_ke[d] = settings.drive_ke
            b.joint_target_kd[d] = settings.drive_kd
            if limits is not None:  # SolverMuJoCo clamps the drive's torque to it (actfrcrange)
                b.joint_effort_limit[d] = float(limits[names.index(b.joint_label[j].split("/")[-1])])
    return b


def _hands_builder(sides: tuple[str, ...], settings: SimSettings):
    import newton
    from newton.solvers import SolverMuJoCo

    b = newton.ModelBuilder()
    SolverMuJoCo.register_custom_attributes(b)
    for side in sides:
        b.add_builder(_hand_builder(side, settings), label_prefix=side)
    return b


def _world_builder(geometry: ObjectGeometry, sides: tuple[str, ...], settings: SimSettings,
                   hull_count: int | None = None, hands=None):
    """One world's builder: the hands (``hands``, a :func:`_hands_builder`, or built here) and the
    object body with its hulls (padded to ``hull_count``)."""
    import newton
    from newton.solvers import SolverMuJoCo

    if hands is None:
        b = _hands_builder(sides, settings)
    else:
        b = newton.ModelBuilder()
        SolverMuJoCo.register_custom_attributes(b)
        b.add_builder(hands)
    body = b.add_body(
        mass=geometry.mass, com=wp.vec3(*geometry.com), inertia=wp.mat33(*geometry.inertia.ravel()),
        lock_inertia=True, label="object",
    )
    cfg = newton.ModelBuilder.ShapeConfig(density=0.0, ke=settings.contact_ke, kd=settings.contact_kd,
                                          gap=settings.contact_gap)
    hulls = geometry.hulls if hull_count is None else padded_hulls(geometry, hull_count)
    for i, (v, f) in enumerate(hulls):
        mesh = newton.Mesh(v.astype(np.float32), f.astype(np.int32).ravel(), compute_inertia=False)
        cfg.collision_group = i + 1   # one group a hull: hulls never collide, hands collide with each (HAND_GROUP)
        b.add_shape_convex_hull(body, mesh=mesh, cfg=cfg, label=f"object_hull{i}")
    return b, body


class BatchedScene:
    """The finalised Newton model of a :class:`TrialBatch`, its solver and states (allocated once).

    ``geometry`` is one object for every world, or a list of objects with ``trials.object_index``
    naming each world's; every object's hulls are padded to the most hulls of the list
    (:func:`padded_hulls`), and each run of consecutive worlds of one object is one
    ``replicate`` of that object's world template."""

    def __init__(self, geometry, trials: TrialBatch, settings: SimSettings, device=None):
        import newton

        self.settings, self.trials = settings, trials
        self.device = wp.get_device(device)
        self.capture_seconds = 0.0  # time spent capturing the CUDA graph (capture())
        self._graph = None
        objects, index = world_objects(geometry, trials)
        hull_count = None if len(objects) == 1 else max(len(g.hulls) for g in objects)
        templates = {}
        hands = _hands_builder(trials.sides, settings) if len(objects) > 1 else None
        builder = newton.ModelBuilder()
        for a, b in object_runs(index):
            k = int(index[a])
            if k not in templates:
                templates[k] = _world_builder(objects[k], trials.sides, settings, hull_count, hands)
            builder.replicate(templates[k][0], b - a)
        template, self.object_body_local = templates[int(index[0])]
        self.layout = scene_layout(geometry, trials, settings)
        self._template = template
        self.model = builder.finalize(device=self.device)
        self._bodies_per_world = template.body_count
        self._write_trials(template)
        self.state_0, self.state_1 = self.model.state(), self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state_0)
        self.solver = _make_solver(self.model, settings)
        # mujoco_warp drops contacts and constraint rows past nconmax / njmax without a word: each world's
        # overflow bits (SolverMuJoCo.OverflowBits) of every step are ORed into _overflowed (overflowed())
        self._observables = None
        if settings.solver == "mujoco":
            from newton.solvers import SolverMuJoCo

            self._observables = self.solver.observables({SolverMuJoCo.ObservableKind.OVERFLOW})
        self._overflowed = wp.zeros(trials.world_count, dtype=wp.int32, device=self.device)
        # SolverMuJoCo finds its own contacts; the others take Newton's, refreshed every step
        self.pipeline = None if settings.solver == "mujoco" else newton.CollisionPipeline(self.model)
        self.contacts = None if self.pipeline is None else self.pipeline.contacts()
        body = self.model.shape_body.numpy()
        is_object = (body >= 0) & (body % self._bodies_per_world == self.object_body_local)
        self._shape_is_object = wp.array(is_object.astype(np.int32), dtype=wp.int32, device=self.device)
        self._touching = wp.zeros(trials.world_count, dtype=wp.int32, device=self.device)

    def rewrite(self, geometry, trials: TrialBatch) -> None:
        """Take another batch of the same layout (:func:`scene_layout` equal): its palms, joint angles, targets,
        friction and gravity written into the model, states and controls reset from the model as a new scene's
        are, the solver told of the change and reset. The model, solver and CUDA graph are kept (their arrays are
        written in place): the results are those of a scene built for ``trials``, without the build."""
        import newton

        if scene_layout(geometry, trials, self.settings) != self.layout:
            raise ValueError("rewrite: the batch's layout (world count, hands, objects per world) is not the scene's")
        self.trials = trials
        self._write_trials(self._template)
        self._place_palm_bodies()
        for fresh, mine in ((self.model.state(), self.state_0), (self.model.state(), self.state_1),
                            (self.model.control(), self.control)):
            for name, value in vars(fresh).items():
                if isinstance(value, wp.array):
                    wp.copy(getattr(mine, name), value)
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state_0)
        flags = (newton.ModelFlags.JOINT_PROPERTIES | newton.ModelFlags.JOINT_DOF_PROPERTIES
                 | newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.MODEL_PROPERTIES)
        self.solver.notify_model_changed(flags)
        if hasattr(self.solver, "reset"):
            self.solver.reset(self.state_0)
        self._overflowed.zero_()

    def _place_palm_bodies(self) -> None:
        """Write the first world's palm placements into mujoco_warp's ``body_pos`` / ``body_quat`` of the palms
        in every world, as a new scene has them. Newton 1.8 makes each palm (a FIXED root joint) a MuJoCo mocap
        body, placed per world through ``mocap_pos`` (which ``notify_model_changed`` writes); a new model's
        ``body_pos`` of it is the template world's palm, and MuJoCo's constants (``body_invweight0``,
        ``dof_invweight0``, ``actuator_acc0``: the constraints' regularisation) are computed there. A rewritten
        scene would keep its first batch's, and its results would differ from a new scene's by ~1e-7 m. The
        values are the compiler's: the position as it is, the quaternion normalised in double precision (wxyz)."""
        import newton

        if not hasattr(self.solver, "mjc_body_to_newton"):
            return
        m = self.model
        joints = m.joint_count // m.world_count
        joint_type, parent, child = (a.numpy()[:joints] for a in (m.joint_type, m.joint_parent, m.joint_child))
        X_p, X_c = m.joint_X_p.numpy()[:joints], m.joint_X_c.numpy()[:joints]
        first = self.solver.mjc_body_to_newton.numpy()[0]   # world 0's MuJoCo bodies -> Newton body
        pos, quat = self.solver.mjw_model.body_pos.numpy(), self.solver.mjw_model.body_quat.numpy()
        for j in np.flatnonzero((joint_type == newton.JointType.FIXED) & (parent < 0)):
            if not np.allclose(X_c[j], [0, 0, 0, 0, 0, 0, 1]):
                raise NotImplementedError("a palm joint with a child frame")
            body = int(np.flatnonzero(first == child[j])[0])
            q = X_p[j, 3:].astype(np.float64)
            pos[:, body] = X_p[j, :3]
            quat[:, body] = (q / np.linalg.norm(q))[[3, 0, 1, 2]]
        self.solver.mjw_model.body_pos.assign(pos)
        self.solver.mjw_model.body_quat.assign(quat)

    def _write_trials(self, template) -> None:
        """Per-world palm placements, joint angles and targets, friction and gravity."""
        import newton

        m, t, W = self.model, self.trials, self.trials.world_count
        X_p = m.joint_X_p.numpy().reshape(W, template.joint_count, 7)
        q = m.joint_q.numpy().reshape(W, -1)
        target = m.joint_target_q.numpy().reshape(W, -1)
        lower = m.joint_limit_lower.numpy().reshape(W, -1)
        upper = m.joint_limit_upper.numpy().reshape(W, -1)
        labels, names = template.joint_label, finger_joint_names()
        for side, pose, goal in zip(t.sides, (t.right_pose, t.left_pose), (t.right_target, t.left_target)):
            mine = [j for j, label in enumerate(labels) if label.startswith(f"{side}/")]
            root = next(j for j in mine if template.joint_type[j] == newton.JointType.FIXED)
            X_p[:, root] = pose_transforms(pose)
            for k, name in enumerate(names):
                j = next(j for j in mine if labels[j].endswith("/" + name))
                qi, di = template.joint_q_start[j], template.joint_qd_start[j]
                q[:, qi] = np.clip(pose[:, 9 + k], lower[:, di], upper[:, di])
                target[:, qi] = np.clip(goal[:, k], lower[:, di], upper[:, di])
        m.joint_X_p.assign(X_p.reshape(-1, 7))
        m.joint_q.assign(q.ravel())
        m.joint_target_q.assign(target.ravel())
        mu = np.repeat(np.maximum(t.friction, MIN_FRICTION).astype(np.float32), template.shape_count)
        m.shape_material_mu.assign(mu)
        m.set_gravity((t.gravity_dir * self.settings.gravity).astype(np.float32))

    def run_recorded(self, record) -> tuple[np.ndarray, np.ndarray, dict]:
        """:meth:`run`, and ``{w: (T, 7)}`` the object's transform at every frame (start included) of
        the worlds ``record``; stepped frame by frame, eagerly, reading the transforms after each."""
        record = list(record)
        if record:
            frames, rest = divmod(self.settings.steps, self.settings.substeps)
            motion = [self.object_poses()[record]]
            for _ in range(frames):
                self.advance(self.settings.substeps)
                motion.append(self.object_poses()[record])
            self.advance(rest)
            if rest:
                motion.append(self.object_poses()[record])
            motion = np.stack(motion, 1)
            return self.object_poses(), self.touching(), {w: motion[k] for k, w in enumerate(record)}
        return (*self.run(), {})

    def run(self) -> tuple[np.ndarray, np.ndarray]:
        """Simulate ``settings.duration`` seconds: (W, 7) final object transforms and (W,) contact flags."""
        self.capture()
        self.launch()
        return self.outputs()

    def capture(self) -> None:
        """On CUDA (``settings.cuda_graph``), record two steps as one CUDA graph on the current stream
        (recorded, not run; the state swap cancels out), from the state buffer the first replay will read: with an
        odd step count, the one :meth:`launch` writes first. Called by :meth:`launch` if not before."""
        import time

        if self._graph is None and self.device.is_cuda and self.settings.cuda_graph and self.settings.steps >= 2:
            t0 = time.perf_counter()
            odd = self.settings.steps % 2   # launch() queues the odd step first: the graph starts where it ends
            if odd:
                self.state_0, self.state_1 = self.state_1, self.state_0
            with wp.ScopedCapture(device=self.device) as capture:
                self.advance(2)
            if odd:
                self.state_0, self.state_1 = self.state_1, self.state_0
            self._graph = capture.graph
            self.capture_seconds = time.perf_counter() - t0

    def launch(self, queue=None) -> None:
        """Queue the whole simulation on the current stream (on CUDA it runs while the host goes on;
        :meth:`outputs` waits for it). ``queue(pairs)``, given: called instead of :meth:`replay` for the captured
        pairs of steps (e.g. to replay them from another thread), after the odd step, if any, was queued."""
        self.capture()
        pairs, odd = divmod(self.settings.steps, 2)
        self.advance(odd)   # every step is the same operation: the odd one first, then the captured pairs
        if self._graph is None:
            self.advance(2 * pairs)
        elif queue is None:
            self.replay(pairs)
        else:
            queue(pairs)

    def replay(self, pairs: int, stream=None) -> None:
        """Queue ``pairs`` replays of the captured two steps on ``stream`` (default: the current one). The CUDA
        driver may block the host once its launch queue is full: a caller that goes on meanwhile replays
        from another thread, naming the stream (the current stream is the device's, not the thread's)."""
        for _ in range(pairs):
            wp.capture_launch(self._graph, stream=stream)

    def outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(W, 7) final object transforms and (W,) contact flags, once the launched simulation is done."""
        return self.object_poses(), self.touching()

    def advance(self, n: int) -> None:
        """Queue ``n`` solver steps (eagerly; :meth:`launch` replays them as a CUDA graph)."""
        for _ in range(n):
            self.state_0.clear_forces()
            if self.pipeline is not None:
                self.pipeline.collide(self.state_0, self.contacts)
            if self._observables is None:
                self.solver.step(self.state_0, self.state_1, self.control, self.contacts, self.settings.dt)
            else:
                self.solver.step(self.state_0, self.state_1, self.control, self.contacts, self.settings.dt,
                                 observables=self._observables)
                wp.launch(sticky_overflow_kernel, dim=self.trials.world_count, device=self.device,
                          inputs=[self._observables.overflow], outputs=[self._overflowed])
            self.state_0, self.state_1 = self.state_1, self.state_0

    def touching(self) -> np.ndarray:
        """(W,) whether some hand geom is within ``contact_tolerance`` of the object (the anchors' rule)."""
        self._touching.zero_()
        if self.pipeline is None:   # MuJoCo's own contact search of the final state (it reaches contact_gap)
            import mujoco_warp

            m, d = self.solver.mjw_model, self.solver.mjw_data   # d holds the last step's integrated state
            with wp.ScopedDevice(self.device):   # mujoco_warp launches on the current device, as the solver does
                mujoco_warp.kinematics(m, d)
                mujoco_warp.collision(m, d)
            wp.launch(
                mujoco_touch_kernel, dim=d.naconmax, device=self.device,
                inputs=[d.nacon, d.contact.geom, d.contact.worldid, d.contact.dist,
                        self.solver.mjc_geom_to_newton_shape, self._shape_is_object, self.settings.contact_tolerance],
                outputs=[self._touching],
            )
            return self._touching.numpy().astype(bool)
        contacts = self.contacts   # Newton's, for the other solvers
        self.pipeline.collide(self.state_0, contacts)
        wp.launch(
            hand_object_touch_kernel, dim=contacts.rigid_contact_max, device=self.device,
            inputs=[contacts.rigid_contact_count, contacts.rigid_contact_shape0, contacts.rigid_contact_shape1,
                    contacts.rigid_contact_point0, contacts.rigid_contact_point1, contacts.rigid_contact_normal,
                    contacts.rigid_contact_margin0, contacts.rigid_contact_margin1, self.model.shape_body,
                    self.model.shape_world, self._shape_is_object, self.state_0.body_q,
                    self.settings.contact_tolerance],
            outputs=[self._touching],
        )
        return self._touching.numpy().astype(bool)

    def overflowed(self) -> np.ndarray:
        """(W,) whether some step of the world ran out of the solver's contact or constraint capacity
        (``settings.nconmax`` / ``njmax``; MuJoCo's solver then dropped some): its outcome is not to be trusted."""
        return self._overflowed.numpy() != 0

    def object_poses(self) -> np.ndarray:
        """(W, 7) object transforms (p, quat xyzw) in the object frame."""
        body_q = self.state_0.body_q.numpy().reshape(self.trials.world_count, self._bodies_per_world, 7)
        return body_q[:, self.object_body_local].copy()   # on the CPU numpy() is a view, and a scene is reused


def world_objects(geometry, trials: TrialBatch) -> tuple[list[ObjectGeometry], np.ndarray]:
    """The objects of a batch and (W,) each world's index into them: ``geometry`` is one
    :class:`ObjectGeometry` (every world) or a list indexed by ``trials.object_index``."""
    W = trials.world_count
    if isinstance(geometry, ObjectGeometry):
        return [geometry], np.zeros(W, np.int64)
    objects = list(geometry)
    index = trials.object_index
    if index is None:
        if len(objects) != 1:
            raise ValueError(f"{len(objects)} objects need trials.object_index naming each world's")
        index = np.zeros(W, np.int64)
    index = np.asarray(index, np.int64)
    if index.shape != (W,) or (W and (index.min() < 0 or index.max() >= len(objects))):
        raise ValueError(f"trials.object_index must be ({W},) indices into the {len(objects)} objects")
    return objects, index


def object_runs(index: np.ndarray) -> list[tuple[int, int]]:
    """The (start, stop) of each run of consecutive worlds of one object (``index``: each world's object)."""
    if not len(index):
        return []
    starts = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])
    return [(int(a), int(b)) for a, b in zip(starts, np.r_[starts[1:], len(index)])]


def scene_layout(geometry, trials: TrialBatch, settings: SimSettings) -> tuple:
    """What a :class:`BatchedScene`'s model holds beyond the per-world trial data (palms, joints, targets,
    friction, gravity): the settings, world count and hands, the hull padding, and each run of consecutive worlds'
    object (its hulls, mass, centre of mass, inertia). Scenes of equal layouts take each other's batches
    (:meth:`BatchedScene.rewrite`)."""
    import hashlib

    objects, index = world_objects(geometry, trials)

    def key(g: ObjectGeometry) -> str:
        h = hashlib.sha1()
        for v, f in g.hulls:
            h.update(np.ascontiguousarray(v, np.float64).tobytes())
            h.update(np.ascontiguousarray(f, np.int64).tobytes())
        h.update(np.asarray([g.mass, *np.ravel(g.com), *np.ravel(g.inertia)], np.float64).tobytes())
        return h.hexdigest()

    keys = [key(g) for g in objects]
    runs = tuple((keys[int(index[a])], b - a) for a, b in object_runs(index))
    padding = None if len(objects) == 1 else max(len(g.hulls) for g in objects)
    return repr(sorted(vars(settings).items())), trials.world_count, tuple(trials.sides), padding, runs


def world_com(geometry, trials: TrialBatch) -> np.ndarray:
    """(W, 3) centre of mass of each world's object (object frame)."""
    objects, index = world_objects(geometry, trials)
    return np.stack([g.com for g in objects])[index]


def _make_solver(model, settings: SimSettings):
    from newton.solvers import SolverFeatherstone, SolverMuJoCo, SolverXPBD

    if settings.solver == "xpbd":
        return SolverXPBD(model, iterations=settings.xpbd_iterations)
    if settings.solver == "featherstone":
        return SolverFeatherstone(model)
    return SolverMuJoCo(  # "mujoco": mujoco_warp with MuJoCo's own (multi-point convex) contacts
        model, cone="elliptic", impratio=settings.impratio, integrator="implicitfast",
        iterations=settings.iterations, ls_iterations=settings.ls_iterations, tolerance=settings.tolerance,
        ls_tolerance=settings.ls_tolerance, ccd_iterations=settings.ccd_iterations, jacobian=settings.jacobian,
        use_mujoco_contacts=True,
        nconmax=settings.nconmax, njmax=settings.njmax, enable_multiccd=settings.multiccd,
    )
