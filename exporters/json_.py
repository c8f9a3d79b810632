"""FBX-compatible JSON: a skeleton and its animation laid out as FBX SDK objects.

The document follows ``fbx_json.schema.json`` (shipped beside this module, see ``SCHEMA_PATH``):
FbxGlobalSettings (axis system, unit scale, frame rate), FbxNodes with their FbxSkeleton type,
RotationOrder, PreRotation (the rest rotation) and Lcl defaults, and one FbxAnimStack whose
FbxAnimCurveNodes hold an FbxAnimCurve per component, keyed at times given both in seconds and
in FbxTime ticks. A script on the DCC side or against the FBX SDK maps each field onto the
object it names. The root gets a translation curve and every node a rotation curve; a Clip has
no scale, so scales stay at the Lcl Scaling default of one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.geometry import quat_multiply
from physcap.records import Clip, Skeleton

from .axes import euler_degrees, from_file, json_text, to_file
from .timing import FrameTiming, frame_timing

SCHEMA_PATH = Path(__file__).with_name("fbx_json.schema.json")
FBX_TICKS_PER_SECOND = 46_186_158_000
FORMAT = "physcap-fbx-json"
_AXIS_SYSTEMS = {  # FBX's Maya Y-up and Z-up axis systems, both right-handed
    "y": {"up": "+Y", "front": "+Z", "coord": "+X", "handedness": "right"},
    "z": {"up": "+Z", "front": "-Y", "coord": "+X", "handedness": "right"},
}
_ORDERS = ("XYZ", "XZY", "YZX", "YXZ", "ZXY", "ZYX")
# FbxTime::EMode of each rate FBX names; any other is eCustom with its CustomFrameRate.
TIME_MODES: dict[Fraction, str] = {
    **{Fraction(rate): f"eFrames{rate}" for rate in (1000, 120, 100, 96, 72, 60, 50, 48, 30, 24)},
    Fraction(25): "ePAL",
    Fraction(30000, 1001): "eNTSCFullFrame",
    Fraction(24000, 1001): "eFilmFullFrame",
    Fraction(60000, 1001): "eFrames59dot94",
    Fraction(120000, 1001): "eFrames119dot88",
}


def _euler(rotations: Rotation, order: str) -> FloatArray:
    """X, Y, Z angles (..., 3), degrees, of FBX rotation order ``order`` (first letter applied
    first, about the parent's fixed axes)."""
    angles = euler_degrees(rotations, order.lower())  # in the order's sequence
    return angles[..., [order.index(axis) for axis in "XYZ"]]


def _from_euler(xyz_degrees: FloatArray, order: str) -> Rotation:
    """Rotations from X, Y, Z angles (..., 3), degrees, of FBX rotation order ``order``."""
    return Rotation.from_euler(
        order.lower(), xyz_degrees[..., ["XYZ".index(axis) for axis in order]], degrees=True
    )


def dumps(
    clip: Clip,
    *,
    metres_per_unit: float = 0.01,
    up: str = "y",
    rotation_order: str = "XYZ",
    name: str = "Take 001",
) -> str:
    """The clip as FBX-compatible JSON text; ``rotation_order`` like "XYZ" (FBX eEulerXYZ)."""
    order = rotation_order.upper()
    if order not in _ORDERS:
        raise ConfigError(f"rotation order must be one of {', '.join(_ORDERS)}, got {rotation_order!r}")
    file_clip = to_file(clip, up, metres_per_unit)
    skeleton = file_clip.skeleton
    n_frames, n_joints = clip.n_frames, len(skeleton.names)
    pre = Rotation.from_quat(skeleton.rest_rotations)
    # Local rotation = PreRotation * Lcl Rotation: the curves hold rest^-1 * rotation.
    rest_inverse = skeleton.rest_rotations * [-1.0, -1.0, -1.0, 1.0]
    lcl = Rotation.from_quat(quat_multiply(rest_inverse, file_clip.rotations).reshape(-1, 4))
    # Unwrapping by whole turns keeps each curve continuous, so FBX's interpolation between keys
    # turns the short way; adding 360 degrees to one angle leaves the rotation unchanged.
    angles = np.unwrap(_euler(lcl, order).reshape(n_frames, n_joints, 3), period=360.0, axis=0)
    nodes = [
        {
            "name": joint,
            "parent": None if parent < 0 else parent,
            "skeletonType": "Root" if parent < 0 else "LimbNode",
            "rotationOrder": f"eEuler{order}",
            "rotationActive": True,
            "preRotation": pre_xyz,
            "lclTranslation": offset,
            "lclRotation": [0.0, 0.0, 0.0],
            "lclScaling": [1.0, 1.0, 1.0],
        }
        for joint, parent, pre_xyz, offset in zip(
            skeleton.names, skeleton.parents, _euler(pre, "XYZ").tolist(), skeleton.offsets.tolist()
        )
    ]
    curve_nodes = [_curve_node(0, "Lcl Translation", file_clip.root_positions)]
    curve_nodes += [_curve_node(j, "Lcl Rotation", angles[:, j]) for j in range(n_joints)]
    timing = frame_timing(clip.times)
    document = {
        "format": FORMAT,
        "version": 1,
        "globalSettings": {
            "axisSystem": _AXIS_SYSTEMS[up],
            "unitScaleFactor": 100.0 * metres_per_unit,
            **_frame_rate(timing),
            "timeUnitsPerSecond": FBX_TICKS_PER_SECOND,
        },
        "nodes": nodes,
        "animStack": {
            "name": name,
            "layerName": "BaseLayer",
            "keyTimes": {
                "seconds": timing.seconds.tolist(),
                "fbxTime": np.rint(timing.seconds * FBX_TICKS_PER_SECOND).astype(np.int64).tolist(),
                "frames": timing.frames.astype(np.int64 if timing.on_whole_frames else np.float64).tolist(),
            },
            "curveNodes": curve_nodes,
        },
    }
    return json_text(document, FORMAT, separators=(",", ":"))


def _frame_rate(timing: FrameTiming) -> dict[str, object]:
    """The rate three ways: FBX's time mode, its float, and the exact fraction where there is one."""
    exact = timing.exact
    return {
        "timeMode": TIME_MODES.get(exact, "eCustom"),
        "frameRate": timing.fps,
        "frameRateExact": None
        if exact is None
        else {
            "numerator": exact.numerator,
            "denominator": exact.denominator,
        },
    }


def _curve_node(node: int, prop: str, values: FloatArray) -> dict[str, object]:
    return {
        "node": node,
        "property": prop,
        "curves": {axis: values[:, k].tolist() for k, axis in enumerate("XYZ")},
    }


def _vector(values: object, where: str) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (3,):
        raise FormatError(f"{where}: expected three numbers")
    return array


def loads(text: str) -> Clip:
    """Parse FBX-compatible JSON into a Clip in the Z-up metre world frame."""
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"not JSON: {exc}") from exc
    if not isinstance(document, Mapping) or document.get("format") != FORMAT:
        raise FormatError(f"not a {FORMAT} document (its 'format' field is missing or different)")
    if document.get("version") != 1:
        raise FormatError(f"{FORMAT} version {document.get('version')!r} is not supported (this reads 1)")
    try:
        return _parse(document)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"{FORMAT}: malformed document ({type(exc).__name__}: {exc})") from exc


def _parse(document: Mapping) -> Clip:
    settings = document["globalSettings"]
    up = next((key for key, axes in _AXIS_SYSTEMS.items() if axes == settings["axisSystem"]), None)
    if up is None:
        raise FormatError(f"axis system {settings['axisSystem']} is not one this reader knows")
    metres_per_unit = float(settings["unitScaleFactor"]) / 100.0
    nodes = document["nodes"]
    names = tuple(str(node["name"]) for node in nodes)
    parents = tuple(-1 if node["parent"] is None else int(node["parent"]) for node in nodes)
    offsets = np.array([_vector(node["lclTranslation"], f"node {node['name']!r}") for node in nodes])
    pre = _from_euler(np.array([_vector(n["preRotation"], f"node {n['name']!r}") for n in nodes]), "XYZ")
    stack = document["animStack"]
    times = np.asarray(stack["keyTimes"]["seconds"], dtype=np.float64)
    n_frames = times.shape[0]
    n_joints = len(nodes)
    translations = np.broadcast_to(offsets, (n_frames, n_joints, 3)).copy()
    angles = np.broadcast_to(
        [_vector(n["lclRotation"], f"node {n['name']!r}") for n in nodes], (n_frames, n_joints, 3)
    ).copy()
    for curve_node in stack["curveNodes"]:
        j = int(curve_node["node"])
        components = [np.asarray(curve_node["curves"][axis], dtype=np.float64) for axis in "XYZ"]
        if any(c.shape != (n_frames,) for c in components):
            raise FormatError(f"curves of node {names[j]!r}: expected {n_frames} keys, one per key time")
        values = np.stack(components, axis=1)
        if curve_node["property"] == "Lcl Translation":
            translations[:, j] = values
        elif curve_node["property"] == "Lcl Rotation":
            angles[:, j] = values
        elif not np.allclose(values, 1.0):
            raise FormatError(f"node {names[j]!r} has scale keys; a Clip animates rotations only")
    if any(not np.allclose(n["lclScaling"], 1.0) for n in nodes):
        raise FormatError("a node has a scale other than one; a Clip animates rotations only")
    rotations = np.zeros((n_frames, n_joints, 4))
    for j, node in enumerate(nodes):
        order = str(node["rotationOrder"]).removeprefix("eEuler")
        if order not in _ORDERS:
            raise FormatError(f"node {names[j]!r}: unknown rotation order {node['rotationOrder']!r}")
        rotations[:, j] = (pre[j] * _from_euler(angles[:, j], order)).as_quat()
    offsets[1:] = np.median(translations[:, 1:], axis=0)
    file_clip = Clip(
        skeleton=Skeleton(names, parents, offsets, pre.as_quat()),
        times=times,
        root_positions=translations[:, 0],
        rotations=rotations,
    )
    return from_file(file_clip, up, metres_per_unit)


def read(path: Path) -> Clip:
    """Read an FBX-compatible JSON file."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read {path}: {exc}") from exc
    try:
        return loads(text)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc
