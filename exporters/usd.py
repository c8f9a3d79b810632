"""USD skeletal animation (UsdSkel), as ``.usda`` text or ``.usdc`` crate files.

Layout written under the default prim ``/<name>`` (a SkelRoot):

- ``Skeleton``: ``joints`` as paths (``pelvis/abdomen/thorax``), ``jointNames`` (the clip's
  own names, which may hold characters a path cannot), ``restTransforms`` (joint-local:
  rest offset and rest rotation) and ``bindTransforms`` (the same rest pose in skeleton space);
- ``Animation`` (SkelAnimation, the skeleton's ``skel:animationSource``): per time code the
  local ``translations`` and ``rotations`` of every joint; ``scales`` are constant ones;
- optionally ``Body/<joint>``: proxy meshes, each bound rigidly to its joint, so a viewer shows
  a body (``Character.proxies()``).

Given a ``rig`` file instead (a USD stage whose skeleton the clip was retargeted onto), the
output is that stage flattened, everything in it kept, with the clip as a new SkelAnimation
bound to its skeleton. Given a .gltf/.glb or .fbx rig, the layout above skins the rig's meshes
(``meshes.read``): ``Meshes/<mesh>`` bound to the skeleton by per-vertex joint indices and
weights, the skeleton's ``bindTransforms`` the rig's bind matrices, ``Materials/<material>`` a
UsdPreviewSurface of the base colour, its texture an image written beside the file.
``read_meshes`` reads a USD rig's skinned meshes and materials the other way, for the glTF and
FBX writers.

Time codes are frames of the rate ``timing.frame_timing`` gives (whole numbers where the clip
takes a nice rate), and ``timeCodesPerSecond`` and ``framesPerSecond`` are that rate: USD holds
it as a double, so 29.97 is 30000/1001's nearest double, 29.97002997002997. ``upAxis`` and
``metersPerUnit`` say how the file's axes and units relate to our Z-up metre world.

Prim names keep the names they come from (the clip's, the joints'): each character outside
ASCII letters, digits and ``_`` becomes ``_`` and a name that would start with a digit (or be
empty) gets ``_`` in front, so the clip ``02_01`` is ``/_02_01`` and ``walk 01`` is
``/walk_01``. ASCII, although USD 24 takes Unicode names, so that older USD builds read them.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import trimesh
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.geometry import matrix_to_quat, quat_to_matrix
from physcap.records import Clip, Skeleton

from .axes import R_WORLD_FILE, check_units, from_file, proxies_in_bind_pose, rest_matrices, to_file
from .meshes import USD_RIGS, Image, Material, RigMeshes, SkinnedMesh, from_polygons
from .meshes import read as read_rig_meshes
from .timing import frame_timing

_UP_TOKENS = {"y": UsdGeom.Tokens.y, "z": UsdGeom.Tokens.z}
_SCALE_TOLERANCE = 1e-4
_NOT_IN_IDENTIFIERS = re.compile(r"[^A-Za-z0-9_]")


def prim_name(name: str) -> str:
    """``name`` as a valid ASCII prim name, changed as little as possible (module docstring)."""
    valid = _NOT_IN_IDENTIFIERS.sub("_", name)
    return valid if valid[:1].isalpha() or valid[:1] == "_" else "_" + valid


def _joint_paths(skeleton: Skeleton) -> list[str]:
    """Joint paths from valid, sibling-unique identifiers made of the joint names."""
    paths: list[str] = []
    for name, parent in zip(skeleton.names, skeleton.parents):
        prefix = "" if parent < 0 else paths[parent] + "/"
        base = prim_name(name)
        path, n = prefix + base, 1
        while path in paths:
            path, n = f"{prefix}{base}_{n}", n + 1
        paths.append(path)
    return paths


def _usd_matrices(T: FloatArray) -> Vt.Matrix4dArray:
    """Column-vector transforms (..., 4, 4) as USD's row-vector matrices."""
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(T, -1, -2)))


def _set_timing(stage: Usd.Stage, codes: FloatArray, fps: float) -> None:
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(float(codes[0]))
    stage.SetEndTimeCode(float(codes[-1]))


def _animate(
    stage: Usd.Stage,
    skel: UsdSkel.Skeleton,
    path: Sdf.Path,
    joints: Vt.TokenArray,
    codes: FloatArray,
    translations: FloatArray,
    rotations: FloatArray,
) -> None:
    """A SkelAnimation at ``path`` of every joint's local translation (F, J, 3) and rotation
    (F, J, 4) at time ``codes`` (F,), bound to ``skel`` as its animation source."""
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(joints)
    anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((len(joints), 3), dtype=np.float16)))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    translations = np.ascontiguousarray(translations, dtype=np.float32)
    rotations = np.ascontiguousarray(rotations, dtype=np.float32)  # GfQuatf is xyzw in memory
    translations_attr = anim.CreateTranslationsAttr().GetPath()
    rotations_attr = anim.CreateRotationsAttr().GetPath()
    layer = stage.GetRootLayer()
    # USD takes time samples one at a time; a change block keeps each one cheap.
    with Sdf.ChangeBlock():
        for code, translation, rotation in zip(codes.tolist(), translations, rotations, strict=True):
            layer.SetTimeSample(translations_attr, code, Vt.Vec3fArray.FromNumpy(translation))
            layer.SetTimeSample(rotations_attr, code, Vt.QuatfArray.FromNumpy(rotation))


def _build_stage(
    stage: Usd.Stage,
    clip: Clip,
    up: str,
    metres_per_unit: float,
    proxies: Mapping[str, trimesh.Trimesh] | None,
    name: str,
) -> None:
    """Author the skeleton, its animation and optional proxy meshes on an empty stage."""
    file_clip = to_file(clip, up, metres_per_unit)
    skeleton = file_clip.skeleton
    timing = frame_timing(clip.times)
    UsdGeom.SetStageUpAxis(stage, _UP_TOKENS[up])
    UsdGeom.SetStageMetersPerUnit(stage, metres_per_unit)
    _set_timing(stage, timing.frames, timing.fps)

    root = UsdSkel.Root.Define(stage, Sdf.Path("/" + prim_name(name)))
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, root.GetPath().AppendChild("Skeleton"))
    joints = Vt.TokenArray(_joint_paths(skeleton))
    local_rest, world_rest = rest_matrices(skeleton)
    skel.CreateJointsAttr(joints)
    skel.CreateJointNamesAttr(Vt.TokenArray(list(skeleton.names)))
    skel.CreateRestTransformsAttr(_usd_matrices(local_rest))
    skel.CreateBindTransformsAttr(_usd_matrices(world_rest))

    translations = np.broadcast_to(skeleton.offsets, (clip.n_frames, len(joints), 3)).copy()
    translations[:, 0] = file_clip.root_positions
    _animate(
        stage,
        skel,
        root.GetPath().AppendChild("Animation"),
        joints,
        timing.frames,
        translations,
        file_clip.rotations,
    )
    if proxies:
        _add_proxies(
            stage,
            root,
            skel,
            skeleton.names,
            proxies_in_bind_pose(proxies, skeleton.names, world_rest, R_WORLD_FILE[up].T, metres_per_unit),
        )


def _rig_stage(clip: Clip, rig: Path, name: str) -> Usd.Stage:
    """The rig's stage, flattened into one layer (its meshes, skinning, materials and the
    asset paths of its textures, anchored where the rig lies), with the clip as a new
    SkelAnimation bound to its skeleton; its rest and bind transforms as they are."""
    rig = Path(rig)
    try:
        source = Usd.Stage.Open(str(rig))
    except Tf.ErrorException as exc:
        raise FormatError(f"rig {rig}: USD cannot open it: {exc}") from exc
    stage = Usd.Stage.Open(source.Flatten())
    try:
        skel = _first_skeleton(stage, None)
        query = UsdSkel.Cache().GetSkelQuery(skel)
        names = _joint_names(skel, query)
    except FormatError as exc:
        raise FormatError(f"rig {rig}: {exc}") from exc
    if sorted(names) != sorted(clip.skeleton.names):
        raise FormatError(
            f"rig {rig}: its skeleton's joints ({len(names)}) are not the clip's "
            f"({len(clip.skeleton.names)}): retarget onto this rig first"
        )
    up = UsdGeom.GetStageUpAxis(stage).lower()
    file_clip = to_file(clip, up, UsdGeom.GetStageMetersPerUnit(stage))
    order = [clip.skeleton.index(joint) for joint in names]  # the clip's joint of each of the rig's
    rest = _as_columns(query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), atRest=True))
    translations = np.broadcast_to(rest[:, :3, 3], (clip.n_frames, len(names), 3)).copy()
    rotations = file_clip.rotations[:, order]
    # The root joint's transform, under the skeleton prim's own placement (read_stage folds it in).
    root = int(np.flatnonzero(np.array(query.GetTopology().GetParentIndices()) < 0)[0])
    T_root = np.tile(np.eye(4), (clip.n_frames, 1, 1))
    T_root[:, :3, :3] = quat_to_matrix(rotations[:, root])
    T_root[:, :3, 3] = file_clip.root_positions
    T_world_skel = _as_columns(UsdGeom.XformCache().GetLocalToWorldTransform(skel.GetPrim()))[0]
    T_root = np.linalg.inv(T_world_skel) @ T_root
    translations[:, root] = T_root[:, :3, 3]
    rotations[:, root] = matrix_to_quat(T_root[:, :3, :3])
    timing = frame_timing(clip.times)
    _set_timing(stage, timing.frames, timing.fps)
    path = skel.GetPath().GetParentPath().AppendChild(prim_name(name))
    while stage.GetPrimAtPath(path):  # beside any animation of the rig's own, which stays
        path = path.GetParentPath().AppendChild(path.name + "_retargeted")
    _animate(stage, skel, path, skel.GetJointsAttr().Get(), timing.frames, translations, rotations)
    return stage


def _carried_rig_stage(
    clip: Clip, rig: Path, up: str, metres_per_unit: float, name: str
) -> tuple[Usd.Stage, dict[str, bytes]]:
    """A stage of the clip whose skeleton skins a glTF or FBX rig's meshes (``_add_rig_meshes``),
    and the rig's images by the file-name suffix they are written under, beside the file."""
    meshes = read_rig_meshes(rig)
    names = clip.skeleton.names
    if sorted(meshes.joint_names) != sorted(names):
        raise FormatError(
            f"rig {rig}: its skin's joints ({len(meshes.joint_names)}) are not the clip's "
            f"({len(names)}): retarget onto this rig first"
        )
    stage = Usd.Stage.CreateInMemory()
    _build_stage(stage, clip, up, metres_per_unit, None, name)
    suffixes: list[str] = []
    for image in meshes.images:
        stem = _free_name(f"_{prim_name(image.name)}", lambda stem, ext=image.suffix: stem + ext in suffixes)
        suffixes.append(stem + image.suffix)
    R_world_file = check_units(up, metres_per_unit)
    in_file = meshes.reframed(R_world_file.T, 1.0 / metres_per_unit)
    _add_rig_meshes(stage, in_file, names, [f"./{name}{suffix}" for suffix in suffixes])
    return stage, {suffix: image.data for suffix, image in zip(suffixes, meshes.images, strict=True)}


def _free_name(base: str, taken: Callable[[str], bool]) -> str:
    """``base``, else ``base_1``, ``base_2``, ...: the first name not ``taken``."""
    name, n = base, 1
    while taken(name):
        name, n = f"{base}_{n}", n + 1
    return name


def _add_rig_meshes(
    stage: Usd.Stage, meshes: RigMeshes, names: tuple[str, ...], image_paths: list[str]
) -> None:
    """The rig's meshes under ``Meshes``, each bound to the skeleton with its joint indices and
    weights (vertex primvars of its influences per vertex) and an identity ``geomBindTransform``
    (the carried meshes lie in their bind space); the skeleton's ``bindTransforms`` the rig's bind
    matrices; its materials as UsdPreviewSurface under ``Materials``, a base colour texture
    read at the ``st`` primvar."""
    root = stage.GetDefaultPrim().GetPath()
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(root.AppendChild("Skeleton")))
    order = meshes.joint_order(names)
    bind = np.tile(np.eye(4), (len(names), 1, 1))
    bind[order] = meshes.bind
    skel.GetBindTransformsAttr().Set(_usd_matrices(bind))
    if not meshes.meshes:
        return
    materials = [
        _preview_material(stage, root.AppendChild("Materials"), material, image_paths)
        for material in meshes.materials
    ]
    scope = UsdGeom.Scope.Define(stage, root.AppendChild("Meshes"))
    for mesh in meshes.meshes:
        prim = _free_name(
            prim_name(mesh.name), lambda name: bool(stage.GetPrimAtPath(scope.GetPath().AppendChild(name)))
        )
        usd_mesh = UsdGeom.Mesh.Define(stage, scope.GetPath().AppendChild(prim))
        points = np.asarray(mesh.points, dtype=np.float32)
        usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        counts = np.full(len(mesh.faces), 3, dtype=np.int32)
        usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
        usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.faces.astype(np.int32).ravel()))
        usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        usd_mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
        if mesh.normals is not None:
            usd_mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(mesh.normals.astype(np.float32)))
            usd_mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        if mesh.uvs is not None:
            st = UsdGeom.PrimvarsAPI(usd_mesh).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
            )
            st.Set(Vt.Vec2fArray.FromNumpy(mesh.uvs.astype(np.float32)))
        binding = UsdSkel.BindingAPI.Apply(usd_mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        influences = mesh.joints.shape[1]
        binding.CreateJointIndicesPrimvar(constant=False, elementSize=influences).Set(
            Vt.IntArray.FromNumpy(order[mesh.joints].astype(np.int32).ravel())
        )
        binding.CreateJointWeightsPrimvar(constant=False, elementSize=influences).Set(
            Vt.FloatArray.FromNumpy(mesh.weights.astype(np.float32).ravel())
        )
        binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1.0))
        if mesh.material is not None:
            UsdShade.MaterialBindingAPI.Apply(usd_mesh.GetPrim()).Bind(materials[mesh.material])


def _preview_material(
    stage: Usd.Stage, scope: Sdf.Path, material: Material, image_paths: list[str]
) -> UsdShade.Material:
    """A UsdPreviewSurface of the base colour: the factor, or the texture scaled by it."""
    prim = _free_name(
        prim_name(material.name), lambda name: bool(stage.GetPrimAtPath(scope.AppendChild(name)))
    )
    path = scope.AppendChild(prim)
    usd_material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, path.AppendChild("Surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    color = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    color.Set(Gf.Vec3f(*material.base_color[:3]))
    surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(material.base_color[3])
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    usd_material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    if material.image is not None:
        reader = UsdShade.Shader.Define(stage, path.AppendChild("TexCoords"))
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        texture = UsdShade.Shader.Define(stage, path.AppendChild("BaseColor"))
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(image_paths[material.image])
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*material.base_color))
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
            reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        )
        color.ConnectToSource(texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    return usd_material


def _stage(
    clip: Clip,
    up: str,
    metres_per_unit: float,
    proxies: Mapping[str, trimesh.Trimesh] | None,
    name: str,
    rig: Path | None,
) -> tuple[Usd.Stage, dict[str, bytes]]:
    """The stage to write and the files to write beside it (a glTF rig's images)."""
    if rig is None:
        stage = Usd.Stage.CreateInMemory()
        _build_stage(stage, clip, up, metres_per_unit, proxies, name)
        return stage, {}
    if proxies:
        raise ConfigError("give proxies or a rig, not both: a rig brings its own meshes")
    if Path(rig).suffix.lower() in USD_RIGS:  # a USD rig comes back as its own stage
        return _rig_stage(clip, rig, name), {}
    return _carried_rig_stage(clip, Path(rig), up, metres_per_unit, name)


def _add_proxies(
    stage: Usd.Stage,
    root: UsdSkel.Root,
    skel: UsdSkel.Skeleton,
    names: tuple[str, ...],
    placed: list[tuple[int, trimesh.Trimesh]],
) -> None:
    """One mesh per joint, its points in the bind pose, skinned wholly to that joint."""
    body = UsdGeom.Scope.Define(stage, root.GetPath().AppendChild("Body"))
    for j, mesh in placed:
        points = np.asarray(mesh.vertices, dtype=np.float32)
        faces = np.asarray(mesh.faces, dtype=np.int32)
        usd_mesh = UsdGeom.Mesh.Define(stage, body.GetPath().AppendChild(prim_name(names[j])))
        usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
        usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel()))
        usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        usd_mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
        binding = UsdSkel.BindingAPI.Apply(usd_mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([j]))
        binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))


def dumps_usda(
    clip: Clip,
    *,
    up: str = "y",
    metres_per_unit: float = 1.0,
    proxies: Mapping[str, trimesh.Trimesh] | None = None,
    name: str = "animation",
    rig: Path | None = None,
) -> str | dict[str, bytes]:
    """The clip as ``.usda`` text; ``proxies``: meshes in link frames keyed by joint name;
    ``rig``: a USD file whose skeleton's joints are the clip's (a clip retargeted onto it):
    written is its stage with the clip bound as its skeleton's animation (``up`` and
    ``metres_per_unit`` are then the rig's); or a .gltf/.glb or .fbx rig, whose meshes the
    clip's skeleton skins. A rig with images is written as several files: ``{".usda": text, suffix:
    image}``, each image as ``{name}_{image name}.png`` (or ``.jpg``) beside the file."""
    stage, images = _stage(
        clip, up, metres_per_unit, proxies, name, rig
    )  # held: the layer lives as long as it
    text = stage.GetRootLayer().ExportToString()
    return {".usda": text.encode(), **images} if images else text


def dumps_usdc(
    clip: Clip,
    *,
    up: str = "y",
    metres_per_unit: float = 1.0,
    proxies: Mapping[str, trimesh.Trimesh] | None = None,
    name: str = "animation",
    rig: Path | None = None,
) -> bytes | dict[str, bytes]:
    """The clip as a ``.usdc`` crate file's bytes (options and images as ``dumps_usda``)."""
    stage, images = _stage(clip, up, metres_per_unit, proxies, name, rig)
    # The crate writer only writes files: export to a private temporary folder, read it back.
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "clip.usdc"
        if not stage.GetRootLayer().Export(str(path)):
            raise FormatError("USD could not write the .usdc crate")
        crate = path.read_bytes()
    return {".usdc": crate, **images} if images else crate


def _decompose(T: FloatArray, what: str) -> tuple[FloatArray, FloatArray]:
    """Translations (..., 3) and quat_xyzw rotations (..., 4) of rigid transforms (..., 4, 4)."""
    R = T[..., :3, :3]
    scales = np.linalg.norm(R, axis=-2)
    if np.any(np.abs(scales - 1.0) > _SCALE_TOLERANCE):
        raise FormatError(f"{what}: scaled joints are not supported (a Clip animates rotations only)")
    return T[..., :3, 3].copy(), matrix_to_quat(R)


def _as_columns(matrices: object) -> FloatArray:
    """USD row-vector matrices as column-vector transforms (N, 4, 4)."""
    return np.swapaxes(np.array(matrices, dtype=np.float64).reshape(-1, 4, 4), -1, -2)


def _first_skeleton(stage: Usd.Stage, skeleton_path: str | None) -> UsdSkel.Skeleton:
    """The Skeleton prim at ``skeleton_path``, or the stage's first."""
    if skeleton_path is not None:
        skel = UsdSkel.Skeleton.Get(stage, Sdf.Path(skeleton_path))
        if not skel:
            raise FormatError(f"no Skeleton prim at {skeleton_path}")
        return skel
    found = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    if not found:
        raise FormatError("the stage has no Skeleton prim")
    return UsdSkel.Skeleton(found[0])


def _joint_names(skel: UsdSkel.Skeleton, query: UsdSkel.SkeletonQuery) -> list[str]:
    """The joints' names in the skeleton's order: ``jointNames``, else the last element of each path."""
    if not query:
        raise FormatError(f"{skel.GetPath()}: not a valid skeleton")
    joints = [str(j) for j in query.GetJointOrder()]
    names = list(skel.GetJointNamesAttr().Get() or [])
    return names if len(names) == len(joints) else [Sdf.Path(j).name for j in joints]


def read_stage(stage: Usd.Stage, skeleton_path: str | None = None) -> Clip:
    """The animated skeleton of a stage (the first Skeleton prim unless a path is given)."""
    skel = _first_skeleton(stage, skeleton_path)
    query = UsdSkel.Cache().GetSkelQuery(skel)
    names = _joint_names(skel, query)
    parents = [int(p) for p in query.GetTopology().GetParentIndices()]
    if parents.count(-1) != 1:
        raise FormatError(f"{skel.GetPath()}: expected one root joint, found {parents.count(-1)}")

    rest = query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), atRest=True)
    offsets, rest_rotations = _decompose(_as_columns(rest), f"{skel.GetPath()} rest pose")
    anim_query = query.GetAnimQuery()
    codes = sorted(anim_query.GetJointTransformTimeSamples()) if anim_query else []
    if not codes:
        codes = [stage.GetStartTimeCode() if stage.HasAuthoredTimeCodeRange() else 0.0]
    local = np.stack([_as_columns(query.ComputeJointLocalTransforms(Usd.TimeCode(c))) for c in codes])
    # The skeleton prim's own placement moves the whole hierarchy: fold it into the root.
    T_world_skel = _as_columns(UsdGeom.XformCache().GetLocalToWorldTransform(skel.GetPrim()))[0]
    local[:, 0] = T_world_skel @ local[:, 0]
    translations, rotations = _decompose(local, f"{skel.GetPath()} animation")
    offsets[1:] = np.median(translations[:, 1:], axis=0)
    fps = stage.GetTimeCodesPerSecond()
    file_clip = Clip(
        skeleton=Skeleton(tuple(names), tuple(parents), offsets, rest_rotations),
        times=np.array(codes) / fps,
        root_positions=translations[:, 0],
        rotations=rotations,
    )
    up = UsdGeom.GetStageUpAxis(stage).lower()
    return from_file(file_clip, up, UsdGeom.GetStageMetersPerUnit(stage))


def read(path: Path, *, skeleton_path: str | None = None) -> Clip:
    """Read a skeletal animation from a USD file (any format USD opens)."""
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        raise FormatError(f"{path}: USD cannot open it: {exc}") from exc
    try:
        return read_stage(stage, skeleton_path)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc


def loads(text: str, *, skeleton_path: str | None = None) -> Clip:
    """Read a skeletal animation from ``.usda`` text."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    try:
        ok = layer.ImportFromString(text)
    except Tf.ErrorException as exc:
        raise FormatError(f"not valid .usda text: {exc}") from exc
    if not ok:
        raise FormatError("not valid .usda text")
    return read_stage(Usd.Stage.Open(layer), skeleton_path)


# -- a rig's meshes, for other formats -------------------------------------------------------

_TEXTURE_SUFFIXES = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}
_PREVIEW_DIFFUSE = (0.18, 0.18, 0.18)  # UsdPreviewSurface's diffuseColor where none is authored


def read_meshes(path: Path) -> RigMeshes:
    """The meshes a USD rig's first skeleton skins (``meshes.RigMeshes``, in our world): each
    skinned Mesh's polygons as triangles (``meshes.from_polygons``), its per-point influences
    (``skel:jointIndices``/``jointWeights``, constant ones spread to every point, a mesh's own
    ``skel:joints`` order mapped to the skeleton's), its points placed by its
    ``geomBindTransform`` and the skeleton prim's transform (the mesh's own transform is not
    read: UsdSkel skins in the skeleton's space), normals and the ``st`` primvar (or the one
    its texture reads); the skeleton's ``bindTransforms``; a bound UsdPreviewSurface's
    ``diffuseColor`` and ``opacity``, or the UsdUVTexture on its ``diffuseColor`` (its
    ``scale`` the base colour; PNG or JPEG). Blend shapes, dual-quaternion skinning, meshes
    bound to another skeleton and other textures raise a FormatError naming them."""
    path = Path(path)
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        raise FormatError(f"rig {path}: USD cannot open it: {exc}") from exc
    try:
        return _usd_rig_meshes(stage)
    except FormatError as exc:
        raise FormatError(f"rig {path}: {exc}") from exc


def _usd_rig_meshes(stage: Usd.Stage) -> RigMeshes:
    skel = _first_skeleton(stage, None)
    cache = UsdSkel.Cache()
    query = cache.GetSkelQuery(skel)
    names = _joint_names(skel, query)
    order = [str(joint) for joint in query.GetJointOrder()]
    T_world_skel = _as_columns(UsdGeom.XformCache().GetLocalToWorldTransform(skel.GetPrim()))[0]
    authored = skel.GetBindTransformsAttr().Get()
    if authored is not None and len(authored) == len(order):
        bind = _as_columns(authored)
    else:  # no bind pose: the rest pose binds
        bind = _as_columns(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), atRest=True))
    images: list[Image] = []
    materials: dict[Sdf.Path, tuple[int, str]] = {}  # material prim -> our material, its UV primvar
    carried: list[Material] = []
    meshes = []
    for root in (UsdSkel.Root(p) for p in stage.Traverse() if p.IsA(UsdSkel.Root)):
        cache.Populate(root, Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
            if binding.GetSkeleton().GetPrim() != skel.GetPrim():
                raise FormatError(f"meshes are bound to a second skeleton, {binding.GetSkeleton().GetPath()}")
            for target in binding.GetSkinningTargets():
                material, _ = UsdShade.MaterialBindingAPI(target.GetPrim()).ComputeBoundMaterial()
                if material and material.GetPath() not in materials:
                    materials[material.GetPath()] = (len(carried), _uv_primvar(material))
                    carried.append(_preview_material_of(material, images))
                slot = materials[material.GetPath()] if material else (None, "st")
                meshes.append(_skinned_usd_mesh(target, order, T_world_skel, *slot))
    in_file = RigMeshes(tuple(names), T_world_skel @ bind, tuple(meshes), tuple(carried), tuple(images))
    up = UsdGeom.GetStageUpAxis(stage).lower()
    return in_file.reframed(
        check_units(up, UsdGeom.GetStageMetersPerUnit(stage)), UsdGeom.GetStageMetersPerUnit(stage)
    )


def _per_corner_values(
    primvar: UsdGeom.Primvar, counts: np.ndarray, corners: np.ndarray
) -> FloatArray | None:
    """A primvar's values (flattened where indexed) at every face corner (C, width)."""
    if not primvar or not primvar.HasValue():
        return None
    values = np.array(primvar.ComputeFlattened(), dtype=np.float64)
    interpolation = primvar.GetInterpolation()
    if interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return values[corners]
    if interpolation == UsdGeom.Tokens.faceVarying:
        return values
    if interpolation == UsdGeom.Tokens.uniform:
        return values[np.repeat(np.arange(len(counts)), counts)]
    return np.broadcast_to(values.reshape(1, -1), (len(corners), values.size)).copy()


def _skinned_usd_mesh(
    target: UsdSkel.SkinningQuery,
    order: list[str],
    T_world_skel: FloatArray,
    material: int | None,
    uv_primvar: str,
) -> SkinnedMesh:
    prim = target.GetPrim()
    what = str(prim.GetPath())
    if not prim.IsA(UsdGeom.Mesh):
        raise FormatError(f"{what} is skinned but is no Mesh: only meshes are carried")
    if target.HasBlendShapes():
        raise FormatError(f"mesh {what} has blend shapes, which are not carried")
    if target.GetSkinningMethod() != UsdSkel.Tokens.classicLinear:
        raise FormatError(
            f"mesh {what} is skinned by {target.GetSkinningMethod()}: only linear blend skinning is carried"
        )
    mesh = UsdGeom.Mesh(prim)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    corners = np.array(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    influences = target.ComputeVaryingJointInfluences(len(points))
    if not influences:
        raise FormatError(f"mesh {what}: its joint influences are not valid")
    n_influences = target.GetNumInfluencesPerComponent()
    joints = np.array(influences[0], dtype=np.int64).reshape(len(points), n_influences)
    weights = np.array(influences[1], dtype=np.float64).reshape(len(points), n_influences)
    if target.GetJointOrder():  # the mesh's own joint order: into the skeleton's
        joints = np.array([order.index(str(joint)) for joint in target.GetJointOrder()])[joints]
    primvars = UsdGeom.PrimvarsAPI(mesh)
    normals = _per_corner_values(primvars.GetPrimvar("normals"), counts, corners)
    if normals is None and mesh.GetNormalsAttr().HasValue():
        values = np.array(mesh.GetNormalsAttr().Get(), dtype=np.float64)
        normals = values if mesh.GetNormalsInterpolation() == UsdGeom.Tokens.faceVarying else values[corners]
    uvs = _per_corner_values(primvars.GetPrimvar(uv_primvar), counts, corners)
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:  # each polygon's corners reversed
        starts = np.repeat(np.cumsum(counts) - counts, counts)
        within = np.arange(len(corners)) - starts
        flipped = starts + np.repeat(counts, counts) - 1 - within
        corners = corners[flipped]
        normals = None if normals is None else normals[flipped]
        uvs = None if uvs is None else uvs[flipped]
    T_bind = T_world_skel @ _as_columns(target.GetGeomBindTransform())[0]
    return from_polygons(
        prim.GetName(),
        points,
        counts,
        corners,
        joints,
        weights,
        T_bind,
        normals=normals,
        uvs=uvs,
        material=material,
    )


def _uv_primvar(material: UsdShade.Material) -> str:
    """The primvar the material's base colour texture reads its coordinates from ("st" by default)."""
    texture = _diffuse_texture(material)
    st = texture.GetInput("st") if texture else None
    if st and st.HasConnectedSource():
        reader = UsdShade.Shader(st.GetConnectedSources()[0][0].source.GetPrim())
        varname = reader.GetInput("varname")
        if varname and varname.Get():
            return str(varname.Get())
    return "st"


def _diffuse_texture(material: UsdShade.Material) -> UsdShade.Shader | None:
    surface = material.ComputeSurfaceSource()[0]
    diffuse = surface.GetInput("diffuseColor") if surface else None
    if not diffuse or not diffuse.HasConnectedSource():
        return None
    shader = UsdShade.Shader(diffuse.GetConnectedSources()[0][0].source.GetPrim())
    return shader if shader.GetIdAttr().Get() == "UsdUVTexture" else None


def _preview_material_of(material: UsdShade.Material, images: list[Image]) -> Material:
    """A bound material's base colour (a UsdPreviewSurface's; white where it has none) and its
    diffuse texture's image, appended to ``images``."""
    surface = material.ComputeSurfaceSource()[0]
    if not surface or surface.GetIdAttr().Get() != "UsdPreviewSurface":
        return Material(material.GetPrim().GetName(), (1.0, 1.0, 1.0, 1.0))
    opacity = surface.GetInput("opacity")
    alpha = float(opacity.Get()) if opacity and opacity.Get() is not None else 1.0
    diffuse = surface.GetInput("diffuseColor")
    color = tuple(diffuse.Get()) if diffuse and diffuse.Get() is not None else _PREVIEW_DIFFUSE
    texture = _diffuse_texture(material)
    image = None
    if texture is not None:
        asset = texture.GetInput("file").Get() if texture.GetInput("file") else None
        if asset is None or not asset.resolvedPath:
            raise FormatError(
                f"texture {getattr(asset, 'path', None)!r} of {material.GetPath()} is not found"
            )
        suffix = _TEXTURE_SUFFIXES.get(Path(asset.resolvedPath).suffix.lower())
        if suffix is None:
            raise FormatError(f"texture {asset.path!r}: only PNG and JPEG images are carried")
        images.append(Image(Path(asset.resolvedPath).stem, Path(asset.resolvedPath).read_bytes(), suffix))
        image = len(images) - 1
        scale = texture.GetInput("scale")
        color, alpha = (
            ((1.0, 1.0, 1.0), alpha)
            if not scale or scale.Get() is None
            else (tuple(scale.Get())[:3], alpha * float(scale.Get()[3]))
        )
    red, green, blue = (float(c) for c in color)
    return Material(material.GetPrim().GetName(), (red, green, blue, alpha), image)
