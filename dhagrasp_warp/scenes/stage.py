"""USD authoring: the stage, its looks, the object and the hands as simulation-ready prims.

Layout (all under the default prim ``/World``; metres, kilograms, Z up)::

    /World/PhysicsScene                      UsdPhysics.Scene (gravity -Z, 9.81 m/s^2)
    /World/Looks/DisplayColor                UsdPreviewSurface reading primvars:displayColor
    /World/Looks/Friction                    UsdPhysics.MaterialAPI (static = dynamic friction)
    /World/Prototypes  (class)               meshes written once: object, right and left links
    /World/Grasps/grasp_0007                 Xform at the grasp's grid offset; the object frame
        HandColliders   UsdPhysics.CollisionGroup filtered against itself: hand shapes never
                        collide with hand shapes (the MJCF's contype/conaffinity), only the object
        Object          Xform  RigidBodyAPI, MassAPI (density)
            visual      Mesh   -> prototype, uniform scale, GeomSubsets "part", primvars:contact*
            piece_000   Mesh   -> prototype, purpose guide, CollisionAPI, MeshCollisionAPI
        RightHand       Xform  ArticulationRootAPI
            palm ... thdistal  Xform  RigidBodyAPI, MassAPI (MJCF inertials)
                visual         Mesh   -> prototype (link frame)
                C_ffdistal     Capsule / Cube, purpose guide, CollisionAPI
            joints/root        FixedJoint world -> palm (the hands are fixed in space)
            joints/FFJ3 ...    RevoluteJoint, limits in degrees, DriveAPI:angular
        LeftHand        same, mirrored (proper transforms, reflected meshes)

Bodies are siblings under their hand (the layout PhysX and Newton expect of articulations);
each carries translate (double3) + orient (quatd) relative to its grasp Xform.
"""

from __future__ import annotations

import numpy as np
import torch
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

from dhagrasp_warp.rotation import mat_to_quat, matrix_to_quat

from .options import StageOptions
from .rig import HandRig, joint_frames

HAND_COLOURS = {"right": (0.22, 0.47, 0.85), "left": (0.92, 0.50, 0.16)}
OBJECT_COLOUR = (0.72, 0.72, 0.70)
PART_COLOURS = ((0.55, 0.75, 0.55), (0.80, 0.72, 0.45), (0.60, 0.60, 0.82), (0.80, 0.55, 0.60),
                (0.50, 0.75, 0.80), (0.75, 0.60, 0.45))
CONTACT_COLOUR = (0.85, 0.10, 0.10)


def init_stage(stage: Usd.Stage, start: int = 0, end: int = 0, fps: float = 30.0, gravity=None) -> None:
    """Units, up axis, time range, default prim ``/World`` and a physics scene with
    ``gravity`` (3,) m/s^2 (default 9.81 down -Z)."""
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    if end > start:
        stage.SetStartTimeCode(start)
        stage.SetEndTimeCode(end)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
    g = np.array([0.0, 0.0, -9.81]) if gravity is None else np.asarray(gravity, dtype=np.float64)
    scene = UsdPhysics.Scene.Define(stage, "/World/PhysicsScene")
    scene.CreateGravityDirectionAttr(_gf_vec(g / np.linalg.norm(g)))
    scene.CreateGravityMagnitudeAttr(float(np.linalg.norm(g)))


def define_looks(stage: Usd.Stage, options: StageOptions) -> tuple[UsdShade.Material, UsdShade.Material]:
    """(display material reading primvars:displayColor, physics friction material)."""
    UsdGeom.Scope.Define(stage, "/World/Looks")
    display = UsdShade.Material.Define(stage, "/World/Looks/DisplayColor")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/DisplayColor/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    reader = UsdShade.Shader.Define(stage, "/World/Looks/DisplayColor/ColorReader")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(*OBJECT_COLOUR))
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        reader.ConnectableAPI(), "result")
    display.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")

    physics = UsdShade.Material.Define(stage, "/World/Looks/Friction")
    api = UsdPhysics.MaterialAPI.Apply(physics.GetPrim())
    api.CreateStaticFrictionAttr(float(options.friction))
    api.CreateDynamicFrictionAttr(float(options.friction))
    api.CreateRestitutionAttr(0.0)
    return display, physics


def define_hand_group(stage: Usd.Stage, path: str) -> Usd.CollectionAPI:
    """A collision group filtered against itself: hand shapes collide with the object only."""
    group = UsdPhysics.CollisionGroup.Define(stage, path)
    group.CreateFilteredGroupsRel().AddTarget(group.GetPath())
    return group.GetCollidersCollectionAPI()


def _extent(points: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0)), Gf.Vec3f(*points.max(axis=0))])


def define_mesh(stage: Usd.Stage, path: str, verts: np.ndarray, faces: np.ndarray) -> UsdGeom.Mesh:
    """A polygonal (not subdivided) triangle mesh with its extent."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(verts, np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(_extent(verts))
    return mesh


def connected_pieces(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The mesh split into its connected components (sharing vertices), each re-indexed."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(vertices),) * 2)
    _, label = connected_components(graph, directed=False)
    pieces = []
    for c in np.unique(label[faces[:, 0]]):
        f = faces[label[faces[:, 0]] == c]
        used, inverse = np.unique(f, return_inverse=True)
        pieces.append((vertices[used], inverse.reshape(-1, 3)))
    return pieces


def define_object_prototype(stage: Usd.Stage, root: str, obj, approximation: str) -> dict:
    """Under ``root``: ``visual``, the normalised mesh (``obj.vertices``) with its parts as the
    GeomSubset family "part" (a partition of the faces), primvars:part and per-face part colours;
    and the collider meshes: one per connected component for convexHull (the pieces of a CoACD
    decomposition, the convex primitives of the demo set), else the whole mesh. Returns
    {"visual": path, "colliders": [paths]}."""
    mesh = define_mesh(stage, f"{root}/visual", obj.vertices, obj.faces)
    pv = UsdGeom.PrimvarsAPI(mesh)
    if obj.face_part is None:
        mesh.CreateDisplayColorAttr([Gf.Vec3f(*OBJECT_COLOUR)])
    else:
        colours = np.asarray(PART_COLOURS, np.float32)[obj.face_part % len(PART_COLOURS)]
        pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform).Set(
            Vt.Vec3fArray.FromNumpy(colours))
        pv.CreatePrimvar("part", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
            Vt.IntArray.FromNumpy(obj.face_part.astype(np.int32)))
        for i, name in enumerate(obj.part_names):
            faces = np.flatnonzero(obj.face_part == i).astype(np.int32)
            UsdGeom.Subset.CreateGeomSubset(mesh, Tf.MakeValidIdentifier(name), UsdGeom.Tokens.face,
                                            Vt.IntArray.FromNumpy(faces), "part", UsdGeom.Tokens.partition)
    pieces = connected_pieces(obj.vertices, obj.faces) if approximation == "convexHull" else \
        [(obj.vertices, obj.faces)]
    colliders = [str(define_mesh(stage, f"{root}/piece_{i:03d}", v, f).GetPath()) for i, (v, f) in enumerate(pieces)]
    return {"visual": str(mesh.GetPath()), "colliders": colliders}


def define_hand_prototypes(stage: Usd.Stage, root: str, rig: HandRig) -> dict:
    """Link meshes (body frame) under ``root``; returns body name -> prototype path."""
    return {name: str(define_mesh(stage, f"{root}/{name}", *m).GetPath())
            for name, m in zip(rig.names, rig.meshes) if m is not None}


def _bind(prim: Usd.Prim, material: UsdShade.Material, purpose=UsdShade.Tokens.allPurpose) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material, UsdShade.Tokens.weakerThanDescendants, purpose)


def _referenced_mesh(stage: Usd.Stage, path: str, prototype: str) -> UsdGeom.Mesh:
    prim = stage.DefinePrim(path, "Mesh")
    prim.GetReferences().AddInternalReference(prototype)
    return UsdGeom.Mesh(prim)


def add_object(stage, path: str, prototype: dict, scale: float, looks, options: StageOptions,
               contact: np.ndarray | None = None) -> UsdGeom.Xform:
    """The object as a rigid body at ``path`` (its frame = the grasp frame): the prototype's
    visual mesh and colliders (purpose guide) scaled by ``scale``. ``contact`` (V,) or (2, V)
    in [0, 1] (right, left) per vertex adds primvars:contact (or contact_right / contact_left)
    and a red heat map as displayColor."""
    display, physics = looks
    body = UsdGeom.Xform.Define(stage, path)
    UsdPhysics.RigidBodyAPI.Apply(body.GetPrim())
    UsdPhysics.MassAPI.Apply(body.GetPrim()).CreateDensityAttr(float(options.object_density))
    mesh = _referenced_mesh(stage, f"{path}/visual", prototype["visual"])
    mesh.AddScaleOp().Set(Gf.Vec3f(float(scale)))
    _bind(mesh.GetPrim(), display)
    for proto in prototype["colliders"]:
        piece = _referenced_mesh(stage, f"{path}/{proto.rsplit('/', 1)[1]}", proto)
        piece.AddScaleOp().Set(Gf.Vec3f(float(scale)))
        piece.CreatePurposeAttr(UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(piece.GetPrim())
        UsdPhysics.MeshCollisionAPI.Apply(piece.GetPrim()).CreateApproximationAttr(options.approximation)
        _bind(piece.GetPrim(), physics, "physics")
    if contact is not None:
        pv = UsdGeom.PrimvarsAPI(mesh)
        names = ["contact"] if contact.ndim == 1 else ["contact_right", "contact_left"]
        for name, c in zip(names, np.atleast_2d(contact)):
            pv.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
                Vt.FloatArray.FromNumpy(c.astype(np.float32)))
        heat = np.atleast_2d(contact).max(axis=0)[:, None]
        colours = (1.0 - heat) * np.asarray(OBJECT_COLOUR) + heat * np.asarray(CONTACT_COLOUR)
        pv.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec3fArray.FromNumpy(colours.astype(np.float32)))
    return body


def _gf_rot(R: np.ndarray) -> Gf.Quatf:
    w, x, y, z = mat_to_quat(R)
    return Gf.Quatf(float(w), float(x), float(y), float(z))


def _gf_vec(v) -> Gf.Vec3f:
    return Gf.Vec3f(*(float(x) for x in v))


def _add_collider(stage, path: str, geom: dict) -> Usd.Prim:
    if geom["type"] == "capsule":
        shape = UsdGeom.Capsule.Define(stage, path)
        shape.CreateAxisAttr(UsdGeom.Tokens.z)
        shape.CreateRadiusAttr(float(geom["size"][0]))
        shape.CreateHeightAttr(2.0 * float(geom["size"][1]))
    else:
        shape = UsdGeom.Cube.Define(stage, path)
        shape.CreateSizeAttr(2.0)
    shape.AddTranslateOp().Set(Gf.Vec3d(*geom["pos"]))
    shape.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(*(float(q) for q in geom["quat"])))
    if geom["type"] == "box":
        shape.AddScaleOp().Set(_gf_vec(geom["size"]))
    shape.CreatePurposeAttr(UsdGeom.Tokens.guide)
    shape.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(shape, Usd.TimeCode.Default()))
    UsdPhysics.CollisionAPI.Apply(shape.GetPrim())
    return shape.GetPrim()


def add_hand(stage, path: str, rig: HandRig, prototypes: dict, looks, group: Usd.CollectionAPI,
             joints: np.ndarray, palm_world: np.ndarray, options: StageOptions) -> list[UsdGeom.Xform]:
    """One hand as an articulation at ``path``; returns its body Xforms (rig order), whose
    transforms the caller sets. ``joints`` (22,) are the drive targets and initial joint
    positions; ``palm_world`` (4, 4) is the palm in the world frame for the root FixedJoint."""
    display, physics = looks
    hand = UsdGeom.Xform.Define(stage, path)
    UsdPhysics.ArticulationRootAPI.Apply(hand.GetPrim())
    colour = [Gf.Vec3f(*HAND_COLOURS[rig.side])]
    bodies = []
    for k, name in enumerate(rig.names):
        body = UsdGeom.Xform.Define(stage, f"{path}/{name}")
        UsdPhysics.RigidBodyAPI.Apply(body.GetPrim())
        mass = UsdPhysics.MassAPI.Apply(body.GetPrim())
        mass.CreateMassAttr(float(rig.mass[k]))
        mass.CreateCenterOfMassAttr(_gf_vec(rig.com[k]))
        mass.CreateDiagonalInertiaAttr(_gf_vec(rig.inertia[k]))
        mass.CreatePrincipalAxesAttr(Gf.Quatf(*(float(q) for q in rig.principal[k])))
        if name in prototypes:
            visual = _referenced_mesh(stage, f"{path}/{name}/visual", prototypes[name])
            visual.CreateDisplayColorAttr(colour)
            _bind(visual.GetPrim(), display)
        for geom in rig.colliders[k]:
            prim = _add_collider(stage, f"{path}/{name}/{Tf.MakeValidIdentifier(geom['name'].split(':')[-1])}", geom)
            _bind(prim, physics, "physics")
            group.GetIncludesRel().AddTarget(prim.GetPath())
        bodies.append(body)
    UsdGeom.Scope.Define(stage, f"{path}/joints")
    if options.fixed_hands:
        root = UsdPhysics.FixedJoint.Define(stage, f"{path}/joints/root")
        root.CreateBody1Rel().SetTargets([bodies[0].GetPath()])
        root.CreateLocalPos0Attr(_gf_vec(palm_world[:3, 3]))
        root.CreateLocalRot0Attr(_gf_rot(palm_world[:3, :3]))
        root.CreateLocalPos1Attr(Gf.Vec3f(0.0))
        root.CreateLocalRot1Attr(Gf.Quatf(1.0))
    for k in range(1, len(rig.names)):
        _add_hinge(stage, f"{path}/joints/{rig.joint_names[k]}", rig, k, bodies,
                   float(joints[rig.joint_index[k]]), options)
    return bodies


def _add_hinge(stage, path: str, rig: HandRig, k: int, bodies, angle: float, options) -> None:
    token, p0, R0, p1, R1 = joint_frames(rig, k)
    joint = UsdPhysics.RevoluteJoint.Define(stage, path)
    joint.CreateBody0Rel().SetTargets([bodies[rig.parent[k]].GetPath()])
    joint.CreateBody1Rel().SetTargets([bodies[k].GetPath()])
    joint.CreateAxisAttr(token)
    joint.CreateLocalPos0Attr(_gf_vec(p0))
    joint.CreateLocalRot0Attr(_gf_rot(R0))
    joint.CreateLocalPos1Attr(_gf_vec(p1))
    joint.CreateLocalRot1Attr(_gf_rot(R1))
    j = rig.joint_index[k]
    joint.CreateLowerLimitAttr(float(np.degrees(rig.lower[j])))
    joint.CreateUpperLimitAttr(float(np.degrees(rig.upper[j])))
    drive = UsdPhysics.DriveAPI.Apply(joint.GetPrim(), "angular")
    drive.CreateTypeAttr("force")
    drive.CreateTargetPositionAttr(float(np.degrees(angle)))
    drive.CreateStiffnessAttr(float(np.radians(options.drive_stiffness)))  # per degree
    drive.CreateDampingAttr(float(np.radians(options.drive_damping)))
    prim = joint.GetPrim()  # the initial joint state, as PhysX's JointStateAPI names it
    prim.CreateAttribute("state:angular:physics:position", Sdf.ValueTypeNames.Float).Set(
        float(np.degrees(angle)))
    prim.CreateAttribute("state:angular:physics:velocity", Sdf.ValueTypeNames.Float).Set(0.0)


class XformWriter:
    """translate (double3) + orient (quatd) ops on a prim, set from 4x4 transforms at the
    default time and, for animations, at time codes 0..T-1 (quaternion signs kept continuous
    so interpolation takes the short way)."""

    def __init__(self, xformable: UsdGeom.Xformable):
        self.translate = xformable.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        self.orient = xformable.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)

    def set(self, transforms: np.ndarray, default: int) -> None:
        """``transforms`` (T, 4, 4); frame ``default`` is also the default (non-animated) value."""
        q = matrix_to_quat(torch.from_numpy(transforms[:, :3, :3])).numpy()
        flip = np.concatenate([[1.0], np.sign(np.einsum("ti,ti->t", q[1:], q[:-1]) + 1e-300)])
        q = q * np.cumprod(flip)[:, None]
        t = transforms[:, :3, 3]
        self.translate.Set(Gf.Vec3d(*t[default]))
        self.orient.Set(Gf.Quatd(*q[default]))
        if len(transforms) > 1:
            for i in range(len(transforms)):
                self.translate.Set(Gf.Vec3d(*t[i]), Usd.TimeCode(i))
                self.orient.Set(Gf.Quatd(*q[i]), Usd.TimeCode(i))
