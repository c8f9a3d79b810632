"""Binary FBX (version 7.4): a skeleton, its bind pose and its animation as curves.

Our own writer, by choice: the alternative the issue names, Blender as a Python module
(``bpy``) driving its FBX exporter, is GPL, a 0.5 GB wheel, and exact only with its
``bake_anim_simplify_factor`` set to 0; the node-record format is small and documented by its
readers (Blender's io_scene_fbx, ufbx), so a few hundred lines of numpy write it exactly,
10 000 frames in a fraction of a second, under our licence. ``docs/dcc-import.md`` compares the
two.

The file: the header ``Kaydara FBX Binary  \\0\\x1a\\0`` and version 7400, node records (32-bit
offsets; typed properties; arrays over 128 bytes zlib-compressed) ending in a null record, and
the footer FBX SDK readers expect after it. Its content, as the FBX SDK writes it:

- ``GlobalSettings``: the axis system (``up="y"``: Y up, Z front, X right; ``up="z"``: Z up,
  -Y front, X right; both right-handed), ``UnitScaleFactor`` in centimetres per unit, and the
  frame rate of ``timing.frame_timing``: a whole or NTSC rate is its ``TimeMode``
  (``eFrames60``, ``eNTSCFullFrame`` for 30000/1001, ... as ``json_.TIME_MODES``), any other
  rate ``eCustom`` with ``CustomFrameRate``; ``TimeSpanStart``/``Stop`` the first and last key.
  119.88 fps is written as ``eCustom`` too: its mode (``eFrames119dot88``) is newer than
  Blender's and ufbx's readers, and every reader takes ``CustomFrameRate``.
- per joint a ``Model`` of type ``LimbNode`` with its ``NodeAttribute``: ``Lcl Translation``
  the rest offset, ``PreRotation`` the rest rotation (FBX composes a node as
  ``T * PreRotation * R``, always applying ``PreRotation`` in XYZ order), ``RotationOrder`` the
  order of the curves' Euler angles and ``Lcl Rotation`` zero at rest; a ``BindPose`` with every
  joint's rest transform in the file's space.
- one ``AnimationStack`` (named after the file) and layer: ``Lcl Translation`` curves on the
  root, ``Lcl Rotation`` curves (``rest^-1 * rotation`` as Euler angles, degrees) on every joint,
  linear between keys at FBX ticks (46186158000 per second) of the clip's frames. Each angle
  keeps to the Euler branch nearest the previous frame's and is unwrapped by whole turns, so the
  curves are continuous and a reader's interpolation turns the short way.

Optionally a body (``proxies``: a mesh per joint in that joint's frame, as
``Character().proxies()`` gives): one ``Mesh`` model ``body`` at the scene's root whose
``Geometry`` holds every proxy placed at the bind pose (with vertex normals), deformed by one
``Skin`` with a ``Cluster`` per proxy: its vertices, weight one, bound to its joint
(``TransformLink`` the joint's bind matrix, ``Transform`` its inverse: the mesh lies at the
origin), so the body moves rigidly with the skeleton. Or a glTF rig's meshes (``rig``, read by
``gltf.read_meshes``): a ``Mesh`` model per primitive, laid out the same way, with UVs, a
``Cluster`` per joint it has weight on, bound at the rig's bind matrices (the ``BindPose`` too),
and a Lambert ``Material`` of the base colour whose texture's image is embedded (a ``Video``'s
``Content``).

Read (``read``, ``loads``): the LimbNode models of a binary FBX 7.x file as the skeleton and the
first take's Lcl Translation and Lcl Rotation curves, each joint's local rotation
``PreRotation * Euler(RotationOrder) * PostRotation^-1`` (pivots and offsets are not read),
sampled linearly at the keys of the curve with the most; the file's axes and unit into our
Z-up metre world. A round trip of our own files; other tools' FBX only as far as that goes.

Presets (``target``): ``"unity"`` Y up, metres (``UnitScaleFactor`` 100, imported at scale 1.0;
the default, which Blender imports exactly and other FBX readers convert on import) and
``"unreal"`` Z up, centimetres; ``up`` and ``metres_per_unit`` override the preset's.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.geometry import quat_multiply
from physcap.records import Clip, Skeleton

from .axes import R_WORLD_FILE, euler_degrees, reframe, rest_matrices, to_file
from .json_ import FBX_TICKS_PER_SECOND, TIME_MODES
from .meshes import Image, Material, RigMeshes, SkinnedMesh, from_polygons
from .meshes import read as read_rig_meshes
from .timing import FrameTiming, frame_timing

if TYPE_CHECKING:
    import trimesh

FBX_VERSION = 7400
TARGETS: dict[str, tuple[str, float]] = {"unity": ("y", 1.0), "unreal": ("z", 0.01)}
ROTATION_ORDERS = ("XYZ", "XZY", "YZX", "YXZ", "ZXY", "ZYX")  # FbxEuler::EOrder 0..5
_HEADER = b"Kaydara FBX Binary  \x00\x1a\x00"
# FileId, CreationTime and the footer's id belong together by an unpublished FBX SDK rule: this is
# a set its readers accept (the one Blender's exporter writes), so every file carries the same.
_FILE_ID = bytes.fromhex("28b32aebb624ccc2bfc8b02aa92bfcf1")
_CREATION_TIME = "1970-01-01 10:00:00:000"
_FOOTER_ID = bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e")
_FOOTER_MAGIC = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
_NULL_RECORD = b"\x00" * 13  # end offset, property count and length (uint32 each), name length
# FbxTime::EMode numbers of the names json_.TIME_MODES uses.
_MODE_NUMBERS = {
    "eFrames120": 1,
    "eFrames100": 2,
    "eFrames60": 3,
    "eFrames50": 4,
    "eFrames48": 5,
    "eFrames30": 6,
    "eNTSCFullFrame": 9,
    "ePAL": 10,
    "eFrames24": 11,
    "eFrames1000": 12,
    "eFilmFullFrame": 13,
    "eFrames96": 15,
    "eFrames72": 16,
    "eFrames59dot94": 17,
}
_CUSTOM_MODE = 14
# Each file's axis system: (UpAxis, UpAxisSign, FrontAxis, FrontAxisSign, CoordAxis, CoordAxisSign).
_AXIS_SETTINGS = {"y": (1, 1, 2, 1, 0, 1), "z": (2, 1, 1, -1, 0, 1)}
_LINEAR = 0x4  # FbxAnimCurveDef::eInterpolationLinear
# KeyAttrDataFloat: right slope, next left slope, then the tangent weights (1/3 each, packed as
# two 16-bit numbers) and velocities; FBX SDK readers expect the four even for linear keys.
_KEY_DATA = np.array([0.0, 0.0, np.frombuffer(struct.pack("<I", 0x0D050D05), "<f4")[0], 0.0], "<f4")
_ARRAY_TYPES = {np.dtype("<f4"): b"f", np.dtype("<f8"): b"d", np.dtype("<i4"): b"i", np.dtype("<i8"): b"l"}
_COMPRESS_OVER = 128  # bytes: smaller arrays are stored raw, as the FBX SDK does


# -- node records ------------------------------------------------------------------------


class _Node:
    """One node record: a name, its encoded properties and its child records."""

    __slots__ = ("name", "properties", "children")

    def __init__(self, name: str, *properties: bytes, children: Sequence[_Node] = ()) -> None:
        self.name = name.encode()
        self.properties = properties
        self.children = list(children)

    def encode(self, offset: int) -> bytes:
        """The record as it lies at byte ``offset`` of the file (its end offset is absolute)."""
        head = 13 + len(self.name)
        props = b"".join(self.properties)
        parts = []
        position = offset + head + len(props)
        for child in self.children:
            parts.append(child.encode(position))
            position += len(parts[-1])
        # A record with children, or with no properties, ends its (possibly empty) list with a null record.
        if self.children or not self.properties:
            parts.append(_NULL_RECORD)
            position += len(_NULL_RECORD)
        return (
            struct.pack("<IIIB", position, len(self.properties), len(props), len(self.name))
            + self.name
            + props
            + b"".join(parts)
        )


def _i32(value: int) -> bytes:
    return b"I" + struct.pack("<i", value)


def _i64(value: int) -> bytes:
    return b"L" + struct.pack("<q", value)


def _f64(value: float) -> bytes:
    return b"D" + struct.pack("<d", value)


def _bool(value: bool) -> bytes:
    return b"C" + struct.pack("<?", value)


def _text(value: str) -> bytes:
    data = value.encode()
    return b"S" + struct.pack("<I", len(data)) + data


def _raw(value: bytes) -> bytes:
    return b"R" + struct.pack("<I", len(value)) + value


def _object_name(name: str, fbx_class: str) -> bytes:
    """An object's name property: name and class joined by the binary format's \\x00\\x01."""
    return _text(f"{name}\x00\x01{fbx_class}")


def _array(values: np.ndarray) -> bytes:
    """A typed array property (float32/64, int32/64), zlib-compressed when over 128 bytes."""
    data = np.ascontiguousarray(values).tobytes()
    encoding = 0
    if len(data) > _COMPRESS_OVER:
        data, encoding = zlib.compress(data, 1), 1
    return _ARRAY_TYPES[values.dtype] + struct.pack("<III", len(values), encoding, len(data)) + data


def _p(name: str, kind: str, label: str, flags: str, *values: bytes) -> _Node:
    """One ``P`` entry of a Properties70 block."""
    return _Node("P", _text(name), _text(kind), _text(label), _text(flags), *values)


def _properties(*entries: _Node) -> _Node:
    return _Node("Properties70", children=entries)


def _vector(kind: str, values: Sequence[float], flags: str = "") -> tuple[str, str, str, bytes, bytes, bytes]:
    """Type, label and flags of a three-double property, and its values."""
    label = {"Vector3D": "Vector"}.get(kind, "")
    return kind, label, flags, _f64(values[0]), _f64(values[1]), _f64(values[2])


def _file(nodes: Sequence[_Node]) -> bytes:
    """Header, the top-level records, their null record and the footer."""
    out = [_HEADER, struct.pack("<I", FBX_VERSION)]
    position = len(_HEADER) + 4
    for node in nodes:
        out.append(node.encode(position))
        position += len(out[-1])
    out.append(_NULL_RECORD)
    position += len(_NULL_RECORD) + len(_FOOTER_ID) + 4
    padding = 16 - position % 16  # to the next multiple of 16; a full 16 when already there
    out += [
        _FOOTER_ID,
        b"\x00" * 4,
        b"\x00" * padding,
        struct.pack("<I", FBX_VERSION),
        b"\x00" * 120,
        _FOOTER_MAGIC,
    ]
    return b"".join(out)


# -- animation values ---------------------------------------------------------------------


def continuous_euler(rotations: FloatArray, order: str) -> FloatArray:
    """X, Y, Z Euler angles (F, J, 3), degrees, of FBX rotation order ``order`` (first letter
    applied first, about the parent's axes) for ``quat_xyzw`` (F, J, 4), continuous over F.

    Every rotation has two angle triples (a, b, c) and (a + 180, 180 - b, c + 180); scipy
    gives the one with |b| <= 90, which jumps by 180 where b passes 90. Each frame takes the
    triple nearer the previous frame's (a choice that flips with a cumulative parity, so it
    is vectorised over frames), then whole turns are unwrapped.
    """
    n_frames, n_joints = rotations.shape[:2]
    angles = euler_degrees(Rotation.from_quat(rotations.reshape(-1, 4)), order.lower())
    angles = angles.reshape(n_frames, n_joints, 3)
    other = angles + [180.0, 0.0, 180.0]
    other[..., 1] = 180.0 - angles[..., 1]

    def gap(a: FloatArray, b: FloatArray) -> FloatArray:
        return np.abs((a - b + 180.0) % 360.0 - 180.0).sum(axis=-1)

    # Frame k switches triple relative to frame k-1 when the other one of k is nearer.
    switch = gap(other[1:], angles[:-1]) < gap(angles[1:], angles[:-1])
    branch = np.concatenate([np.zeros((1, n_joints), bool), np.cumsum(switch, axis=0) % 2 == 1])
    chosen = np.unwrap(np.where(branch[..., None], other, angles), period=360.0, axis=0)
    return chosen[..., [order.index(axis) for axis in "XYZ"]]


def _time_mode(timing: FrameTiming) -> int:
    name = TIME_MODES.get(timing.exact) if timing.exact is not None else None
    return _MODE_NUMBERS.get(name, _CUSTOM_MODE)


def _key_ticks(timing: FrameTiming) -> np.ndarray:
    """Key times in FBX ticks, rounded (a 30000/1001 frame is no whole number of ticks)."""
    return np.rint(timing.seconds * FBX_TICKS_PER_SECOND).astype("<i8")


# -- the document -------------------------------------------------------------------------


class _Ids:
    """Object ids: unique, non-zero (0 is the scene's root), the same for the same clip."""

    def __init__(self) -> None:
        self.last = 1_000_000

    def __call__(self) -> int:
        self.last += 1
        return self.last


def _header_extension() -> list[_Node]:
    stamp = [
        ("Version", 1000),
        ("Year", 1970),
        ("Month", 1),
        ("Day", 1),
        ("Hour", 10),
        ("Minute", 0),
        ("Second", 0),
        ("Millisecond", 0),
    ]
    return [
        _Node(
            "FBXHeaderExtension",
            children=[
                _Node("FBXHeaderVersion", _i32(1003)),
                _Node("FBXVersion", _i32(FBX_VERSION)),
                _Node("EncryptionType", _i32(0)),
                _Node("CreationTimeStamp", children=[_Node(key, _i32(value)) for key, value in stamp]),
                _Node("Creator", _text("physcap exporters.fbx")),
            ],
        ),
        _Node("FileId", _raw(_FILE_ID)),
        _Node("CreationTime", _text(_CREATION_TIME)),
        _Node("Creator", _text("physcap exporters.fbx")),
    ]


def _global_settings(up: str, metres_per_unit: float, timing: FrameTiming, ticks: np.ndarray) -> _Node:
    up_axis, up_sign, front_axis, front_sign, coord_axis, coord_sign = _AXIS_SETTINGS[up]
    integer = ("int", "Integer", "")
    return _Node(
        "GlobalSettings",
        children=[
            _Node("Version", _i32(1000)),
            _properties(
                _p("UpAxis", *integer, _i32(up_axis)),
                _p("UpAxisSign", *integer, _i32(up_sign)),
                _p("FrontAxis", *integer, _i32(front_axis)),
                _p("FrontAxisSign", *integer, _i32(front_sign)),
                _p("CoordAxis", *integer, _i32(coord_axis)),
                _p("CoordAxisSign", *integer, _i32(coord_sign)),
                _p("OriginalUpAxis", *integer, _i32(up_axis)),
                _p("OriginalUpAxisSign", *integer, _i32(up_sign)),
                _p("UnitScaleFactor", "double", "Number", "", _f64(100.0 * metres_per_unit)),
                _p("OriginalUnitScaleFactor", "double", "Number", "", _f64(100.0 * metres_per_unit)),
                _p("TimeMode", "enum", "", "", _i32(_time_mode(timing))),
                _p("TimeProtocol", "enum", "", "", _i32(2)),  # eDefaultProtocol
                _p("SnapOnFrameMode", "enum", "", "", _i32(0)),
                _p("TimeSpanStart", "KTime", "Time", "", _i64(int(ticks[0]))),
                _p("TimeSpanStop", "KTime", "Time", "", _i64(int(ticks[-1]))),
                _p("CustomFrameRate", "double", "Number", "", _f64(timing.fps)),
            ),
        ],
    )


def _curve(key_times: bytes, values: np.ndarray) -> list[_Node]:
    """The children of an AnimationCurve: linear keys at ``key_times`` (an encoded array)."""
    n_keys = len(values)
    return [
        _Node("Default", _f64(float(values[0]))),
        _Node("KeyVer", _i32(4008)),
        _Node("KeyTime", key_times),
        _Node("KeyValueFloat", _array(values.astype("<f4"))),
        _Node("KeyAttrFlags", _array(np.array([_LINEAR], "<i4"))),
        _Node("KeyAttrDataFloat", _array(_KEY_DATA)),
        _Node("KeyAttrRefCount", _array(np.array([n_keys], "<i4"))),
    ]


def _matrix(T: FloatArray) -> bytes:
    """A transform (4, 4) as FBX stores it: 16 doubles, column by column."""
    return _array(np.ascontiguousarray(T.T).ravel().astype("<f8"))


@dataclass(frozen=True, slots=True)
class _Influence:
    """A cluster: the vertices joint ``joint`` moves, their weights, and that joint's bind transform."""

    joint: int
    vertices: np.ndarray
    weights: np.ndarray
    bind: FloatArray


def _layer_element(kind: str, mapping: str, reference: str, *data: _Node) -> _Node:
    return _Node(
        kind,
        _i32(0),
        children=[
            _Node("Version", _i32(101)),
            _Node("Name", _text("")),
            _Node("MappingInformationType", _text(mapping)),
            _Node("ReferenceInformationType", _text(reference)),
            *data,
        ],
    )


def _mesh(
    name: str,
    points: FloatArray,
    faces: np.ndarray,
    normals: FloatArray | None,
    uvs: FloatArray | None,
    has_material: bool,
    influences: Sequence[_Influence],
    joints: tuple[Sequence[str], Sequence[int]],
    new_id: Callable[[], int],
    connect: Callable[..., None],
) -> tuple[list[_Node], int]:
    """A ``Mesh`` model at the scene's root (an identity transform, so each cluster's
    ``Transform`` is its ``TransformLink``'s inverse), its ``Geometry`` of triangles with any
    vertex normals, UVs (by polygon vertex) and material slot, deformed by one ``Skin`` with a
    ``Cluster`` per influence, named after its joint (``joints``: names and model ids); its
    nodes and its model's id."""
    names, model_ids = joints
    polygons = np.array(faces, dtype=np.int64)
    polygons[:, -1] = ~polygons[:, -1]  # a polygon's last index is stored as -(index + 1)
    elements: list[_Node] = []
    if normals is not None:
        elements.append(
            _layer_element(
                "LayerElementNormal",
                "ByVertice",
                "Direct",
                _Node("Normals", _array(normals.ravel().astype("<f8"))),
            )
        )
    if uvs is not None:
        elements.append(
            _layer_element(
                "LayerElementUV",
                "ByPolygonVertex",
                "IndexToDirect",
                _Node("UV", _array(uvs.ravel().astype("<f8"))),
                _Node("UVIndex", _array(np.asarray(faces).ravel().astype("<i4"))),
            )
        )
    if has_material:
        materials = _Node("Materials", _array(np.zeros(1, "<i4")))
        elements.append(_layer_element("LayerElementMaterial", "AllSame", "IndexToDirect", materials))
    layer = [
        _Node("LayerElement", children=[_Node("Type", _text(e.name.decode())), _Node("TypedIndex", _i32(0))])
        for e in elements
    ]
    geometry_id, model_id, skin_id = new_id(), new_id(), new_id()
    nodes = [
        _Node(
            "Geometry",
            _i64(geometry_id),
            _object_name(name, "Geometry"),
            _text("Mesh"),
            children=[
                _Node("GeometryVersion", _i32(124)),
                _Node("Vertices", _array(np.asarray(points).ravel().astype("<f8"))),
                _Node("PolygonVertexIndex", _array(polygons.ravel().astype("<i4"))),
                *elements,
                _Node("Layer", _i32(0), children=[_Node("Version", _i32(100)), *layer]),
            ],
        ),
        _Node(
            "Model",
            _i64(model_id),
            _object_name(name, "Model"),
            _text("Mesh"),
            children=[
                _Node("Version", _i32(232)),
                _properties(_p("DefaultAttributeIndex", "int", "Integer", "", _i32(0))),
                _Node("Shading", _bool(True)),
                _Node("Culling", _text("CullingOff")),
            ],
        ),
        _Node(
            "Deformer",
            _i64(skin_id),
            _object_name(name, "Deformer"),
            _text("Skin"),
            children=[
                _Node("Version", _i32(101)),
                _Node("Link_DeformAcuracy", _f64(50.0)),
            ],
        ),
    ]
    connect("OO", geometry_id, model_id)
    connect("OO", model_id, 0)
    connect("OO", skin_id, geometry_id)
    for influence in influences:
        cluster_id = new_id()
        nodes.append(
            _Node(
                "Deformer",
                _i64(cluster_id),
                _object_name(names[influence.joint], "SubDeformer"),
                _text("Cluster"),
                children=[
                    _Node("Version", _i32(100)),
                    _Node("UserData", _text(""), _text("")),
                    _Node("Indexes", _array(influence.vertices.astype("<i4"))),
                    _Node("Weights", _array(influence.weights.astype("<f8"))),
                    _Node("Transform", _matrix(np.linalg.inv(influence.bind))),
                    _Node("TransformLink", _matrix(influence.bind)),
                ],
            )
        )
        connect("OO", cluster_id, skin_id)
        connect("OO", model_ids[influence.joint], cluster_id)
    return nodes, model_id


def _body(
    proxies: Mapping[str, trimesh.Trimesh],
    names: Sequence[str],
    world_rest: FloatArray,
    file_from_world: FloatArray,
    model_ids: Sequence[int],
    new_id: Callable[[], int],
    connect: Callable[..., None],
) -> tuple[list[_Node], list[int]]:
    """The body (module docstring): every proxy in one mesh, a cluster of weight one per proxy."""
    unknown = sorted(set(proxies) - set(names))
    if unknown:
        raise FormatError(f"proxy meshes for joints the skeleton lacks: {', '.join(unknown)}")
    points, normals, faces, influences = [], [], [], []
    start = 0
    rotation = file_from_world / np.linalg.norm(file_from_world[:, 0])
    for joint, mesh in proxies.items():
        j = names.index(joint)
        placed = world_rest[j, :3, :3]
        local = np.asarray(mesh.vertices, dtype=np.float64) @ file_from_world.T
        points.append(local @ placed.T + world_rest[j, :3, 3])
        normals.append(np.asarray(mesh.vertex_normals, dtype=np.float64) @ rotation.T @ placed.T)
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + start)
        vertices = np.arange(start, start + len(mesh.vertices))
        influences.append(_Influence(j, vertices, np.ones(len(vertices)), world_rest[j]))
        start += len(mesh.vertices)
    nodes, model_id = _mesh(
        "body",
        np.concatenate(points),
        np.concatenate(faces),
        np.concatenate(normals),
        None,
        False,
        influences,
        (names, model_ids),
        new_id,
        connect,
    )
    return nodes, [model_id]


def _rig_meshes(
    meshes: RigMeshes,
    names: Sequence[str],
    model_ids: Sequence[int],
    new_id: Callable[[], int],
    connect: Callable[..., None],
) -> tuple[list[_Node], list[int]]:
    """A rig's meshes (``meshes.RigMeshes`` in the file's frame), each a mesh whose clusters
    are the joints it has weight on, bound at the rig's bind transforms, with its material:
    a Lambert of the base colour, its image embedded in a ``Video``'s ``Content``."""
    order = meshes.joint_order(tuple(names))
    nodes: list[_Node] = []
    mesh_ids: list[int] = []
    material_ids = [new_id() for _ in meshes.materials]
    texture_ids = [new_id() for _ in meshes.images]
    for image, texture_id in zip(meshes.images, texture_ids, strict=True):
        video_id, file_name = new_id(), f"{image.name}{image.suffix}"
        nodes.append(
            _Node(
                "Video",
                _i64(video_id),
                _object_name(image.name, "Video"),
                _text("Clip"),
                children=[
                    _Node("Type", _text("Clip")),
                    _properties(_p("Path", "KString", "XRefUrl", "", _text(file_name))),
                    _Node("UseMipMap", _i32(0)),
                    _Node("Filename", _text(file_name)),
                    _Node("RelativeFilename", _text(file_name)),
                    _Node("Content", _raw(image.data)),
                ],
            )
        )
        nodes.append(
            _Node(
                "Texture",
                _i64(texture_id),
                _object_name(image.name, "Texture"),
                _text(""),
                children=[
                    _Node("Type", _text("TextureVideoClip")),
                    _Node("Version", _i32(202)),
                    _Node("TextureName", _object_name(image.name, "Texture")),
                    _Node("Media", _object_name(image.name, "Video")),
                    _Node("FileName", _text(file_name)),
                    _Node("RelativeFilename", _text(file_name)),
                    _Node("ModelUVTranslation", _f64(0.0), _f64(0.0)),
                    _Node("ModelUVScaling", _f64(1.0), _f64(1.0)),
                    _Node("Texture_Alpha_Source", _text("None")),
                    _Node("Cropping", _i32(0), _i32(0), _i32(0), _i32(0)),
                ],
            )
        )
        connect("OO", video_id, texture_id)
    for material, material_id in zip(meshes.materials, material_ids, strict=True):
        red, green, blue, alpha = material.base_color
        nodes.append(
            _Node(
                "Material",
                _i64(material_id),
                _object_name(material.name, "Material"),
                _text(""),
                children=[
                    _Node("Version", _i32(102)),
                    _Node("ShadingModel", _text("lambert")),
                    _Node("MultiLayer", _i32(0)),
                    _properties(
                        _p("DiffuseColor", "Color", "", "A", _f64(red), _f64(green), _f64(blue)),
                        _p("DiffuseFactor", "Number", "", "A", _f64(1.0)),
                        _p("TransparencyFactor", "Number", "", "A", _f64(1.0 - alpha)),
                    ),
                ],
            )
        )
        if material.image is not None:
            connect("OP", texture_ids[material.image], material_id, "DiffuseColor")
    for mesh in meshes.meshes:
        influences = []
        for k in np.unique(mesh.joints[mesh.weights > 0.0]):
            weights = np.where(mesh.joints == k, mesh.weights, 0.0).sum(axis=1)
            vertices = np.flatnonzero(weights > 0.0)
            influences.append(_Influence(int(order[k]), vertices, weights[vertices], meshes.bind[k]))
        mesh_nodes, mesh_id = _mesh(
            mesh.name,
            mesh.points,
            mesh.faces,
            mesh.normals,
            mesh.uvs,
            mesh.material is not None,
            influences,
            (names, model_ids),
            new_id,
            connect,
        )
        nodes += mesh_nodes
        mesh_ids.append(mesh_id)
        if mesh.material is not None:
            connect("OO", material_ids[mesh.material], mesh_id)
    return nodes, mesh_ids


def _rig_meshes_in_file(rig: Path, names: Sequence[str], up: str, metres_per_unit: float) -> RigMeshes:
    """The rig's meshes (``meshes.read``) in the file's axes and units; refused where its joints
    are not ``names``."""
    meshes = read_rig_meshes(rig)
    if sorted(meshes.joint_names) != sorted(names):
        raise FormatError(
            f"rig {rig}: its skin's joints ({len(meshes.joint_names)}) are not the clip's "
            f"({len(names)}): retarget onto this rig first"
        )
    return meshes.reframed(R_WORLD_FILE[up].T, 1.0 / metres_per_unit)


def dumps(
    clip: Clip,
    *,
    target: str = "unity",
    up: str | None = None,
    metres_per_unit: float | None = None,
    rotation_order: str = "XYZ",
    proxies: Mapping[str, trimesh.Trimesh] | None = None,
    rig: Path | None = None,
    name: str = "Take 001",
) -> bytes:
    """The clip as a binary FBX file's bytes; ``target`` "unity" or "unreal", ``proxies`` meshes in
    link frames keyed by joint name, or ``rig`` a .gltf/.glb rig (the clip retargeted onto it)
    whose meshes, skin and materials the file carries (module docstring)."""
    if proxies and rig is not None:
        raise ConfigError("give proxies or a rig, not both: a rig brings its own meshes")
    if target not in TARGETS:
        raise ConfigError(f"FBX target must be one of {', '.join(TARGETS)}, got {target!r}")
    order = rotation_order.upper()
    if order not in ROTATION_ORDERS:
        raise ConfigError(
            f"rotation order must be one of {', '.join(ROTATION_ORDERS)}, got {rotation_order!r}"
        )
    up = TARGETS[target][0] if up is None else up
    metres_per_unit = TARGETS[target][1] if metres_per_unit is None else metres_per_unit
    file_clip = to_file(clip, up, metres_per_unit)
    skeleton = file_clip.skeleton
    names, parents = skeleton.names, skeleton.parents
    n_joints = len(names)
    timing = frame_timing(clip.times)
    ticks = _key_ticks(timing)

    rest_inverse = skeleton.rest_rotations * [-1.0, -1.0, -1.0, 1.0]
    angles = continuous_euler(quat_multiply(rest_inverse, file_clip.rotations), order)
    pre_rotations = euler_degrees(Rotation.from_quat(skeleton.rest_rotations), "xyz")
    _, world_rest = rest_matrices(skeleton)

    new_id = _Ids()
    model_ids = [new_id() for _ in names]
    objects: list[_Node] = []
    connections: list[_Node] = []

    def connect(kind: str, child: int, parent: int, prop: str | None = None) -> None:
        named = [_text(prop)] if prop else []
        connections.append(_Node("C", _text(kind), _i64(child), _i64(parent), *named))

    for j, joint in enumerate(names):
        attribute_id = new_id()
        objects.append(
            _Node(
                "NodeAttribute",
                _i64(attribute_id),
                _object_name(joint, "NodeAttribute"),
                _text("LimbNode"),
                children=[_Node("TypeFlags", _text("Skeleton"))],
            )
        )
        model = _object_name(joint, "Model")
        objects.append(
            _Node(
                "Model",
                _i64(model_ids[j]),
                model,
                _text("LimbNode"),
                children=[
                    _Node("Version", _i32(232)),
                    _properties(
                        _p("RotationOrder", "enum", "", "", _i32(ROTATION_ORDERS.index(order))),
                        _p("RotationActive", "bool", "", "", _i32(1)),
                        _p(
                            "InheritType", "enum", "", "", _i32(1)
                        ),  # eInheritRSrs: rotation and scale both inherited
                        _p("DefaultAttributeIndex", "int", "Integer", "", _i32(0)),
                        _p("PreRotation", *_vector("Vector3D", pre_rotations[j])),
                        _p("Lcl Translation", *_vector("Lcl Translation", skeleton.offsets[j], "A")),
                        _p("Lcl Rotation", *_vector("Lcl Rotation", (0.0, 0.0, 0.0), "A")),
                        _p("Lcl Scaling", *_vector("Lcl Scaling", (1.0, 1.0, 1.0), "A")),
                    ),
                    _Node("Shading", _bool(True)),
                    _Node("Culling", _text("CullingOff")),
                ],
            )
        )
        connect("OO", attribute_id, model_ids[j])
        connect("OO", model_ids[j], 0 if parents[j] < 0 else model_ids[parents[j]])

    bind = world_rest
    mesh_ids: list[int] = []
    if proxies:
        file_from_world = R_WORLD_FILE[up].T / metres_per_unit
        body, mesh_ids = _body(proxies, names, world_rest, file_from_world, model_ids, new_id, connect)
        objects += body
    elif rig is not None:
        meshes = _rig_meshes_in_file(Path(rig), names, up, metres_per_unit)
        bind = world_rest.copy()
        bind[meshes.joint_order(names)] = meshes.bind
        carried, mesh_ids = _rig_meshes(meshes, names, model_ids, new_id, connect)
        objects += carried
    # The bind pose: each joint where its clusters bind it, each mesh at the origin.
    bound = [*zip(model_ids, bind, strict=True), *((mesh_id, np.eye(4)) for mesh_id in mesh_ids)]
    pose_nodes = [
        _Node("PoseNode", children=[_Node("Node", _i64(model_id)), _Node("Matrix", _matrix(T))])
        for model_id, T in bound
    ]
    pose = _object_name("BindPose", "Pose")
    objects.append(
        _Node(
            "Pose",
            _i64(new_id()),
            pose,
            _text("BindPose"),
            children=[
                _Node("Type", _text("BindPose")),
                _Node("Version", _i32(100)),
                _Node("NbPoseNodes", _i32(len(bound))),
                *pose_nodes,
            ],
        )
    )

    stack_id, layer_id = new_id(), new_id()
    span = [_i64(int(ticks[0])), _i64(int(ticks[-1]))]
    span_keys = ("LocalStart", "LocalStop", "ReferenceStart", "ReferenceStop")
    stack = _object_name(name, "AnimStack")
    objects.append(
        _Node(
            "AnimationStack",
            _i64(stack_id),
            stack,
            _text(""),
            children=[
                _properties(*[_p(key, "KTime", "Time", "", span[k % 2]) for k, key in enumerate(span_keys)]),
            ],
        )
    )
    objects.append(_Node("AnimationLayer", _i64(layer_id), _object_name("BaseLayer", "AnimLayer"), _text("")))
    connect("OO", layer_id, stack_id)
    key_times = _array(ticks)  # encoded once: every curve has the same keys

    def animate(j: int, prop: str, short: str, values: np.ndarray) -> None:
        curve_node_id = new_id()
        objects.append(
            _Node(
                "AnimationCurveNode",
                _i64(curve_node_id),
                _object_name(short, "AnimCurveNode"),
                _text(""),
                children=[
                    _properties(
                        *[
                            _p(f"d|{axis}", "Number", "", "A", _f64(float(values[0, k])))
                            for k, axis in enumerate("XYZ")
                        ]
                    ),
                ],
            )
        )
        connect("OO", curve_node_id, layer_id)
        connect("OP", curve_node_id, model_ids[j], prop)
        for k, axis in enumerate("XYZ"):
            curve_id = new_id()
            objects.append(
                _Node(
                    "AnimationCurve",
                    _i64(curve_id),
                    _object_name("", "AnimCurve"),
                    _text(""),
                    children=_curve(key_times, values[:, k]),
                )
            )
            connect("OP", curve_id, curve_node_id, f"d|{axis}")

    animate(0, "Lcl Translation", "T", file_clip.root_positions)
    for j in range(n_joints):
        animate(j, "Lcl Rotation", "R", angles[:, j])

    counts = Counter(node.name.decode() for node in objects)
    definitions = _Node(
        "Definitions",
        children=[
            _Node("Version", _i32(100)),
            _Node("Count", _i32(1 + sum(counts.values()))),
            _Node("ObjectType", _text("GlobalSettings"), children=[_Node("Count", _i32(1))]),
            *[
                _Node("ObjectType", _text(kind), children=[_Node("Count", _i32(count))])
                for kind, count in counts.items()
            ],
        ],
    )
    document_id = new_id()
    documents = _Node(
        "Documents",
        children=[
            _Node("Count", _i32(1)),
            _Node(
                "Document",
                _i64(document_id),
                _text("Scene"),
                _text("Scene"),
                children=[
                    _properties(
                        _p("SourceObject", "object", "", ""),
                        _p("ActiveAnimStackName", "KString", "", "", _text(name)),
                    ),
                    _Node("RootNode", _i64(0)),
                ],
            ),
        ],
    )
    takes = _Node(
        "Takes",
        children=[
            _Node("Current", _text(name)),
            _Node(
                "Take",
                _text(name),
                children=[
                    _Node("FileName", _text(f"{name}.tak")),
                    _Node("LocalTime", *span),
                    _Node("ReferenceTime", *span),
                ],
            ),
        ],
    )
    return _file(
        [
            *_header_extension(),
            _global_settings(up, metres_per_unit, timing, ticks),
            documents,
            _Node("References"),
            definitions,
            _Node("Objects", children=objects),
            _Node("Connections", children=connections),
            takes,
        ]
    )


# -- reading ------------------------------------------------------------------------------

_SCALARS = {b"Y": "<h", b"C": "<?", b"I": "<i", b"F": "<f", b"D": "<d", b"L": "<q"}
_ARRAYS = {b"f": "<f4", b"d": "<f8", b"l": "<i8", b"i": "<i4", b"b": "<i1"}
_SKELETON_TYPES = ("LimbNode", "Root")


class _Record:
    """A node record as read: its name, decoded properties and child records."""

    __slots__ = ("name", "properties", "children")

    def __init__(self, name: str, properties: list[object], children: list[_Record]) -> None:
        self.name, self.properties, self.children = name, properties, children

    def child(self, name: str) -> _Record | None:
        return next((c for c in self.children if c.name == name), None)

    def props70(self) -> dict[str, list[object]]:
        """Its Properties70 entries: name -> values."""
        block = self.child("Properties70")
        return {} if block is None else {str(p.properties[0]): p.properties[4:] for p in block.children}


def _records(data: bytes) -> list[_Record]:
    """The top-level records of a binary FBX file (version 7.x: 32-bit offsets, 64-bit from 7500)."""
    if not data.startswith(_HEADER[:20]) or len(data) < 27:
        raise FormatError("not a binary FBX file (no 'Kaydara FBX Binary' header)")
    version = struct.unpack_from("<I", data, 23)[0]
    if not 7000 <= version < 8000:
        raise FormatError(f"FBX version {version} is not read (this reads 7.x)")
    head = "<QQQB" if version >= 7500 else "<IIIB"
    head_size = struct.calcsize(head)

    def record(offset: int) -> tuple[_Record | None, int]:
        end, count, _, name_length = struct.unpack_from(head, data, offset)
        if end == 0:
            return None, offset + head_size + name_length
        position = offset + head_size
        name = data[position : position + name_length].decode("ascii", "replace")
        position += name_length
        properties = []
        for _ in range(count):
            kind = data[position : position + 1]
            position += 1
            if kind in _SCALARS:
                properties.append(struct.unpack_from(_SCALARS[kind], data, position)[0])
                position += struct.calcsize(_SCALARS[kind])
            elif kind in _ARRAYS:
                length, encoding, size = struct.unpack_from("<III", data, position)
                raw = data[position + 12 : position + 12 + size]
                raw = zlib.decompress(raw) if encoding else raw
                properties.append(np.frombuffer(raw, _ARRAYS[kind], length))
                position += 12 + size
            elif kind in (b"S", b"R"):
                size = struct.unpack_from("<I", data, position)[0]
                value = data[position + 4 : position + 4 + size]
                properties.append(value.decode("utf-8", "replace") if kind == b"S" else value)
                position += 4 + size
            else:
                raise FormatError(f"FBX record {name!r}: unknown property type {kind!r}")
        children = []
        while position < end:
            child, position = record(position)
            if child is None:
                break
            children.append(child)
        return _Record(name, properties, children), end

    top, position = [], 27
    try:
        while position < len(data):
            node, position = record(position)
            if node is None:
                break
            top.append(node)
    except (struct.error, zlib.error, ValueError) as exc:
        raise FormatError(f"FBX: truncated or corrupt ({exc})") from exc
    return top


def _world_from_file(settings: dict[str, list[object]]) -> FloatArray:
    """R_world_file of a file's axis system: its up to our +Z, its front to -Y, its coord to +X."""
    R = np.zeros((3, 3))
    for axis_key, world in (
        ("CoordAxis", (1.0, 0.0, 0.0)),
        ("UpAxis", (0.0, 0.0, 1.0)),
        ("FrontAxis", (0.0, -1.0, 0.0)),
    ):
        axis = int(settings.get(axis_key, [{"UpAxis": 1, "FrontAxis": 2, "CoordAxis": 0}[axis_key]])[0])
        sign = int(settings.get(axis_key + "Sign", [1])[0])
        R[:, axis] = sign * np.array(world)
    if not np.isclose(np.linalg.det(R), 1.0):
        raise FormatError("FBX axis system is left-handed or degenerate; this reads right-handed ones")
    return R


def _local_rotations(props: dict[str, list[object]], angles: FloatArray) -> FloatArray:
    """A node's local rotations ``quat_xyzw`` (..., 4) for Lcl Rotation ``angles`` (..., 3), degrees:
    PreRotation * Euler(RotationOrder) * PostRotation^-1 (Pre and Post are always XYZ)."""
    order = ROTATION_ORDERS[int(props.get("RotationOrder", [0])[0])]
    pre, post = (
        Rotation.from_euler("xyz", np.asarray(props.get(key, [0.0] * 3), float), degrees=True)
        for key in ("PreRotation", "PostRotation")
    )
    in_order = angles[..., ["XYZ".index(axis) for axis in order]]
    euler = Rotation.from_euler(order.lower(), in_order, degrees=True)
    return (pre * euler * post.inv()).as_quat()


def loads(data: bytes) -> Clip:
    """The skeleton (LimbNode models) and first take of a binary FBX file, in our Z-up metre
    world: local rotations PreRotation * Euler(RotationOrder, Lcl Rotation) * PostRotation^-1
    (rotation and scaling pivots and offsets are not read), curves sampled (linearly) at the
    keys of the curve with the most."""
    top = {record.name: record for record in _records(data)}
    try:
        return _clip(top)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise FormatError(f"FBX: malformed document ({type(exc).__name__}: {exc})") from exc


_Link = tuple[str, int, int, str | None]  # a connection: kind, child, parent, property


def _graph(top: dict[str, _Record]) -> tuple[dict[str, list[object]], float, dict[int, _Record], list[_Link]]:
    """A file's settings, metres per unit, objects by id and connections."""
    if "Objects" not in top:
        raise FormatError("FBX has no Objects")
    settings = top["GlobalSettings"].props70() if "GlobalSettings" in top else {}
    metres_per_unit = float(settings.get("UnitScaleFactor", [1.0])[0]) / 100.0
    objects = {int(r.properties[0]): r for r in top["Objects"].children if r.properties}
    links = [
        (
            str(c.properties[0]),
            int(c.properties[1]),
            int(c.properties[2]),
            str(c.properties[3]) if len(c.properties) > 3 else None,
        )
        for c in (top["Connections"].children if "Connections" in top else [])
    ]
    return settings, metres_per_unit, objects, links


def _object_label(record: _Record) -> str:
    """An object's own name, without the binary format's ``\x00\x01Class``."""
    return str(record.properties[1]).split("\x00\x01")[0]


def _model_parents(objects: dict[int, _Record], links: list[_Link], models: Sequence[int]) -> dict[int, int]:
    """Each of ``models``' parent in the scene: the model (or the root, 0) it is connected to;
    a bone is also connected to the clusters it moves, which are not its parents."""
    return {
        child: parent
        for kind, child, parent, _ in links
        if kind == "OO"
        and child in models
        and (parent == 0 or getattr(objects.get(parent), "name", "") == "Model")
    }


def _clip(top: dict[str, _Record]) -> Clip:
    settings, metres_per_unit, objects, links = _graph(top)
    models = [i for i, r in objects.items() if r.name == "Model" and r.properties[2] in _SKELETON_TYPES]
    parent_of = _model_parents(objects, links, models)
    roots = [m for m in models if parent_of.get(m) not in models]
    if len(roots) != 1:
        raise FormatError(f"FBX skeleton: {len(roots)} root LimbNodes; a Skeleton has one root")
    order: list[int] = []
    stack = roots[:]
    while stack:  # depth-first, parents before children, siblings in file order
        model = stack.pop()
        order.append(model)
        stack += reversed([m for m in models if parent_of.get(m) == model])
    index = {model: k for k, model in enumerate(order)}

    stacks = [i for i, r in objects.items() if r.name == "AnimationStack"]
    layers = {c for kind, c, p, _ in links if kind == "OO" and stacks and p == stacks[0]}
    curve_nodes = {c for kind, c, p, _ in links if kind == "OO" and p in layers}
    # (model, property) -> component -> (key times in seconds, values)
    animated: dict[tuple[int, str], dict[str, tuple[FloatArray, FloatArray]]] = {}
    target_of = {
        child: (parent, prop)
        for kind, child, parent, prop in links
        if kind == "OP" and child in curve_nodes and parent in index and prop
    }
    for kind, child, parent, prop in links:
        curve = objects.get(child)
        if kind == "OP" and parent in target_of and prop and getattr(curve, "name", "") == "AnimationCurve":
            key_times = np.asarray(curve.child("KeyTime").properties[0], np.float64) / FBX_TICKS_PER_SECOND
            values = np.asarray(curve.child("KeyValueFloat").properties[0], np.float64)
            animated.setdefault(target_of[parent], {})[prop.removeprefix("d|")] = (key_times, values)
    all_keys = [t for channels in animated.values() for t, _ in channels.values()]
    times = max(all_keys, key=len) if all_keys else np.zeros(1)
    n_frames = len(times)

    def channel(model: int, prop: str, default: Sequence[object]) -> FloatArray:
        curves = animated.get((model, prop), {})
        return np.stack(
            [
                np.interp(times, *curves[axis]) if axis in curves else np.full(n_frames, float(value))
                for axis, value in zip("XYZ", default, strict=True)
            ],
            axis=1,
        )

    n_joints = len(order)
    translations, rotations = np.zeros((n_frames, n_joints, 3)), np.zeros((n_frames, n_joints, 4))
    rest, offsets = np.zeros((n_joints, 4)), np.zeros((n_joints, 3))
    names = []
    for k, model in enumerate(order):
        record = objects[model]
        names.append(_object_label(record))
        props = record.props70()
        if not np.allclose(np.asarray(props.get("Lcl Scaling", [1.0, 1.0, 1.0]), dtype=float), 1.0):
            raise FormatError(f"FBX joint {names[-1]!r} is scaled; a Clip holds rigid joints only")
        lcl_rest = np.asarray(props.get("Lcl Rotation", [0.0] * 3), float)
        rotations[:, k] = _local_rotations(props, channel(model, "Lcl Rotation", lcl_rest))
        rest[k] = _local_rotations(props, lcl_rest)
        offsets[k] = np.asarray(props.get("Lcl Translation", [0.0] * 3), float)
        translations[:, k] = channel(model, "Lcl Translation", offsets[k])
    offsets[1:] = np.median(translations[:, 1:], axis=0)  # a Clip animates the root's translation only
    parents = tuple(-1 if k == 0 else index[parent_of[m]] for k, m in enumerate(order))
    file_clip = Clip(Skeleton(tuple(names), parents, offsets, rest), times, translations[:, 0], rotations)
    return reframe(file_clip, _world_from_file(settings), metres_per_unit)


def read(path: Path) -> Clip:
    """Read the skeleton and first take of a binary FBX file."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
    try:
        return loads(data)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc


# -- a rig's meshes, for other formats -------------------------------------------------------

_IMAGE_SUFFIXES = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}


def read_meshes(path: Path) -> RigMeshes:
    """The skinned meshes of a binary FBX rig (``meshes.RigMeshes``, in our world): each Mesh
    model's Geometry, triangulated (fans), split where a control point has several normals or
    UVs, skinned by its Skin's clusters; each joint bound at its cluster's ``TransformLink``
    (else its BindPose matrix, else its rest pose); the model's first Lambert/Phong
    ``DiffuseColor`` and its texture's image (embedded ``Content`` or a PNG/JPEG file beside the
    rig). Each mesh lies where its clusters bind it (``TransformLink * Transform``; the mesh
    model's own transform is not read, as skinning ignores it). A mesh without a skin or with
    blend shapes, several materials on one mesh, an image that is not PNG or JPEG, or a skeleton
    under a transformed node (which ``loads`` does not fold in) raise a FormatError naming it."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc
    try:
        return _meshes({record.name: record for record in _records(data)}, path.parent)
    except FormatError as exc:
        raise FormatError(f"rig {path}: {exc}") from exc
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise FormatError(f"rig {path}: malformed FBX ({type(exc).__name__}: {exc})") from exc


def _read_matrix(values: object) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(4, 4).T  # stored column by column


def _meshes(top: dict[str, _Record], folder: Path) -> RigMeshes:
    settings, metres_per_unit, objects, links = _graph(top)
    joints = [i for i, r in objects.items() if r.name == "Model" and r.properties[2] in _SKELETON_TYPES]
    if not joints:
        raise FormatError("FBX has no LimbNode skeleton")
    children_of: dict[int, list[tuple[int, str | None]]] = {}
    for _, child, parent, prop in links:
        children_of.setdefault(parent, []).append((child, prop))

    def linked(parent: int, name: str, subclass: str | None = None, prop: str | None = None) -> list[int]:
        """The objects called ``name`` (of ``subclass``) connected to ``parent`` (on ``prop``)."""
        return [
            child
            for child, on in children_of.get(parent, [])
            if child in objects
            and objects[child].name == name
            and (subclass is None or objects[child].properties[2] == subclass)
            and (prop is None or on == prop)
        ]

    parent_of = _model_parents(objects, links, joints)
    for above in {parent_of.get(j, 0) for j in joints} - set(joints) - {0}:
        props = objects[above].props70()
        moved = any(
            not np.allclose(np.asarray(props.get(key, [default] * 3), float), default)
            for key, default in (
                ("Lcl Translation", 0.0),
                ("Lcl Rotation", 0.0),
                ("Lcl Scaling", 1.0),
                ("PreRotation", 0.0),
                ("PostRotation", 0.0),
            )
        )
        if moved:
            raise FormatError(
                f"its skeleton hangs under {_object_label(objects[above])!r}, whose transform the FBX "
                "reader does not fold in: apply it to the skeleton first"
            )
    bind = _rest_worlds(objects, links, joints)
    for pose in (r for r in objects.values() if r.name == "Pose"):
        for node in pose.children:
            joint = int(node.child("Node").properties[0]) if node.name == "PoseNode" else None
            if joint in joints:
                bind[joints.index(joint)] = _read_matrix(node.child("Matrix").properties[0])
    materials: dict[int, int] = {}  # Material object -> our material
    images: list[Image] = []
    carried: list[Material] = []
    meshes = []
    for model in (i for i, r in objects.items() if r.name == "Model" and r.properties[2] == "Mesh"):
        name = _object_label(objects[model])
        skins = [
            skin for geometry in linked(model, "Geometry") for skin in linked(geometry, "Deformer", "Skin")
        ]
        if not skins:
            raise FormatError(f"mesh {name!r} has no Skin: only skinned meshes are carried")
        if any(linked(geometry, "Deformer", "BlendShape") for geometry in linked(model, "Geometry")):
            raise FormatError(f"mesh {name!r} has blend shapes, which are not carried")
        (geometry,) = linked(model, "Geometry")
        influences = []
        for cluster in linked(skins[0], "Deformer", "Cluster"):
            record = objects[cluster]
            (bone,) = [b for b in linked(cluster, "Model") if b in joints]
            link = _read_matrix(record.child("TransformLink").properties[0])
            bind[joints.index(bone)] = link
            indexes, weights = record.child("Indexes"), record.child("Weights")
            influences.append(
                (
                    joints.index(bone),
                    np.asarray(indexes.properties[0] if indexes else [], dtype=np.int64),
                    np.asarray(weights.properties[0] if weights else [], dtype=np.float64),
                    link @ _read_matrix(record.child("Transform").properties[0]),
                )
            )
        found = linked(model, "Material")
        if found and found[0] not in materials:
            materials[found[0]] = len(carried)
            carried.append(_read_material(objects[found[0]], linked, objects, folder, images))
        material = materials[found[0]] if found else None
        meshes.append(_skinned_geometry(name, objects[geometry], influences, material))
    in_file = RigMeshes(
        tuple(_object_label(objects[j]) for j in joints), bind, tuple(meshes), tuple(carried), tuple(images)
    )
    return in_file.reframed(_world_from_file(settings), metres_per_unit)


def _rest_worlds(objects: dict[int, _Record], links: list[_Link], joints: list[int]) -> FloatArray:
    """Each joint's world rest transform (J, 4, 4) in the file's frame, from its Lcl Translation
    and rest rotation (as ``loads`` reads them) down the LimbNode hierarchy."""
    parent_of = _model_parents(objects, links, joints)
    local = np.tile(np.eye(4), (len(joints), 1, 1))
    for k, joint in enumerate(joints):
        props = objects[joint].props70()
        lcl_rest = np.asarray(props.get("Lcl Rotation", [0.0] * 3), float)
        local[k, :3, :3] = Rotation.from_quat(_local_rotations(props, lcl_rest)).as_matrix()
        local[k, :3, 3] = np.asarray(props.get("Lcl Translation", [0.0] * 3), float)

    def world(k: int) -> FloatArray:
        parent = parent_of.get(joints[k])
        return local[k] if parent not in joints else world(joints.index(parent)) @ local[k]

    return np.array([world(k) for k in range(len(joints))])


def _read_material(
    record: _Record,
    linked: Callable[..., list[int]],
    objects: dict[int, _Record],
    folder: Path,
    images: list[Image],
) -> Material:
    """A material's diffuse colour (times its factor) and (appended to ``images``) its diffuse
    texture's image."""
    props = record.props70()
    factor = float(props.get("DiffuseFactor", [1.0])[0])  # FBX's diffuse is colour x factor
    red, green, blue = (factor * float(c) for c in props.get("DiffuseColor", [1.0, 1.0, 1.0])[:3])
    alpha = 1.0 - float(props.get("TransparencyFactor", [0.0])[0])
    textures = linked(int(record.properties[0]), "Texture", prop="DiffuseColor")
    image = None
    if textures:
        images.append(
            _read_image([objects[v] for v in linked(textures[0], "Video")] + [objects[textures[0]]], folder)
        )
        image = len(images) - 1
    return Material(_object_label(record), (red, green, blue, alpha), image)


def _read_image(sources: list[_Record], folder: Path) -> Image:
    """A texture's image: the ``Content`` embedded in its Video (or itself), else the file its
    ``RelativeFilename`` (or ``FileName``) names beside the rig."""
    names = [
        str(r.child(key).properties[0]).replace("\\", "/")
        for r in sources
        for key in ("RelativeFilename", "FileName", "Filename")
        if r.child(key) and r.child(key).properties[0]
    ]
    if not names:
        raise FormatError("a texture names no image file")
    suffix = _IMAGE_SUFFIXES.get(Path(names[0]).suffix.lower())
    if suffix is None:
        raise FormatError(f"texture {names[0]!r}: only PNG and JPEG images are carried")
    content = next((r.child("Content").properties[0] for r in sources if r.child("Content")), b"")
    if not content:
        try:
            content = (folder / names[0]).read_bytes()
        except OSError as exc:
            raise FormatError(f"cannot read the texture {names[0]!r}: {exc.strerror}") from exc
    return Image(Path(names[0]).stem, bytes(content), suffix)


def _per_corner(element: _Record | None, values: str, width: int, corners: np.ndarray) -> FloatArray | None:
    """A layer element's values (normals, UVs) at every polygon corner (C, width)."""
    if element is None or element.child(values) is None:
        return None
    mapping = str(element.child("MappingInformationType").properties[0])
    reference = str(element.child("ReferenceInformationType").properties[0])
    data = np.asarray(element.child(values).properties[0], dtype=np.float64).reshape(-1, width)
    if reference in ("IndexToDirect", "Index"):
        data = data[np.asarray(element.child(values + "Index").properties[0], dtype=np.int64)]
    if mapping in ("ByVertice", "ByVertex", "ByControlPoint"):
        return data[corners]
    if mapping == "ByPolygonVertex":
        return data
    raise FormatError(f"{element.name} mapped {mapping} is not read")


def _skinned_geometry(
    name: str,
    geometry: _Record,
    influences: list[tuple[int, np.ndarray, np.ndarray, FloatArray]],
    material: int | None,
) -> SkinnedMesh:
    """One Geometry as a triangle mesh at its bind place (``meshes.from_polygons``), with its
    clusters' joints and weights."""
    binds = [placed for *_, placed in influences]
    if not binds:
        raise FormatError(f"mesh {name!r}: its Skin has no clusters")
    if not all(np.allclose(placed, binds[0], atol=1e-6) for placed in binds):
        raise FormatError(f"mesh {name!r}: its clusters bind it at different places")
    elements = {e.name: e for e in geometry.children if e.name.startswith("LayerElement")}
    material_element = elements.get("LayerElementMaterial")
    if material_element is not None and material_element.child("Materials") is not None:
        if len(set(np.asarray(material_element.child("Materials").properties[0]).tolist())) > 1:
            raise FormatError(f"mesh {name!r} has several materials, which are not carried")
    control = np.asarray(geometry.child("Vertices").properties[0], dtype=np.float64).reshape(-1, 3)
    polygon_vertices = np.asarray(geometry.child("PolygonVertexIndex").properties[0], dtype=np.int64)
    corners = np.where(polygon_vertices < 0, ~polygon_vertices, polygon_vertices)
    counts = np.diff(np.concatenate([[-1], np.flatnonzero(polygon_vertices < 0)]))
    n_influences = max(1, max(np.bincount(np.concatenate([v for _, v, _, _ in influences]), minlength=1)))
    joints = np.zeros((len(control), n_influences), dtype=np.int64)
    weights = np.zeros((len(control), n_influences))
    filled = np.zeros(len(control), dtype=np.int64)
    for joint, vertices, vertex_weights, _ in influences:
        joints[vertices, filled[vertices]] = joint
        weights[vertices, filled[vertices]] = vertex_weights
        filled[vertices] += 1
    return from_polygons(
        name,
        control,
        counts,
        corners,
        joints,
        weights,
        binds[0],
        normals=_per_corner(elements.get("LayerElementNormal"), "Normals", 3, corners),
        uvs=_per_corner(elements.get("LayerElementUV"), "UV", 2, corners),
        material=material,
    )
