"""glTF 2.0 skeletal animation: ``.gltf`` JSON with its ``.bin`` buffer, or one ``.glb`` file.

Written: one node per joint (rest offset as ``translation``, rest rotation as ``rotation``),
a skin over them whose ``inverseBindMatrices`` invert the rest pose, and one animation with a
translation channel for the root and a rotation channel for every joint, keyed at the clip's
times (LINEAR). glTF is right-handed, Y up, metres: the clip is turned into that frame.
Accessor data is float32, as glTF engines expect. glTF has no frame rate: the key times are
those of the rate ``timing.frame_timing`` gives (whole frames of 60 are float32(k / 60) s), and
the animation's ``extras.physcap`` states it: ``frameRate`` (a double) and ``frameRateExact``
(``{"numerator", "denominator"}``, or null for a measured rate) and ``startTime``. Given
``proxies``, a ``body`` node draws them as one skinned mesh (``_body_mesh``). Given a ``rig``
file instead (a .gltf/.glb whose skin the clip was retargeted onto), the output is a copy of
that file, everything in it kept, with the animation added on its joint nodes.

Read: the first skin (its joints, their node hierarchy and rest TRS, any transform of the nodes
above the skeleton folded into the root) and the first animation's translation and rotation
channels on those joints, resampled onto one time line where channels differ; where the
animation states its rate, the keys are put back on its whole frames. ``read_meshes`` reads a
rig's skinned meshes and base colour materials (``meshes.RigMeshes``), for the writers that
carry a glTF rig's character into another format.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote, unquote

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from physcap.arrays import FloatArray
from physcap.errors import ConfigError, FormatError
from physcap.records import Clip, Skeleton

from .axes import R_WORLD_FILE, from_file, json_text, proxies_in_bind_pose, rest_matrices, to_file
from .meshes import GLTF_RIGS, Image, Material, RigMeshes, SkinnedMesh
from .meshes import read as read_rig_meshes
from .timing import GRID_TOLERANCE, frame_timing

if TYPE_CHECKING:
    import trimesh


_FLOAT = 5126  # accessor componentType: 32-bit float
_COMPONENT_TYPES = {
    np.dtype("<f4"): _FLOAT,
    np.dtype("u1"): 5121,
    np.dtype("<u2"): 5123,
    np.dtype("<u4"): 5125,
}  # float32, unsigned byte, short, int
_COMPONENT_DTYPES = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963  # bufferView targets: vertex data, indices
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942
_IMAGE_TYPES = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".webp": "image/webp",
    ".ktx2": "image/ktx2",
}
# A plain matte grey: the body is a mannequin, shaded by the viewer's lights.
_BODY_MATERIAL = {
    "name": "body",
    "pbrMetallicRoughness": {
        "baseColorFactor": [0.72, 0.74, 0.78, 1.0],
        "metallicFactor": 0.0,
        "roughnessFactor": 0.8,
    },
}


class _Binary:
    """The binary buffer being written and the accessors and buffer views that describe it
    (``accessors`` and ``views``: those of a document being added to)."""

    def __init__(self, accessors: list[dict] | None = None, views: list[dict] | None = None) -> None:
        self.blobs: list[bytes] = []
        self.views: list[dict] = [] if views is None else views
        self.accessors: list[dict] = [] if accessors is None else accessors
        self.length = 0

    def raw(self, data: bytes) -> int:
        """Append ``data``; its offset in the buffer. Every piece starts 4-byte aligned, as
        float data and vertex attributes must."""
        offset = self.length
        self.blobs.append(data + b"\0" * (-len(data) % 4))
        self.length += len(self.blobs[-1])
        return offset

    def view(self, data: bytes, target: int | None = None) -> int:
        """A buffer view of ``data``; its index."""
        view = {"buffer": 0, "byteOffset": self.raw(data), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        return len(self.views) - 1

    def add(self, array: NDArray, kind: str, *, target: int | None = None, with_bounds: bool = False) -> int:
        """An accessor of ``array`` (float32 or unsigned integers) as ``kind`` rows; its index."""
        data = np.ascontiguousarray(array)
        rows = data.reshape(len(data), -1)
        accessor = {
            "bufferView": self.view(data.tobytes(), target),
            "componentType": _COMPONENT_TYPES[data.dtype],
            "count": len(rows),
            "type": kind,
        }
        if with_bounds:
            accessor["min"] = rows.min(axis=0).tolist()
            accessor["max"] = rows.max(axis=0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def buffer(self) -> bytes:
        return b"".join(self.blobs)


def _body_mesh(binary: _Binary, placed: list[tuple[int, trimesh.Trimesh]], n_joints: int) -> dict:
    """One mesh of one primitive holding every proxy, each vertex skinned wholly to its proxy's joint.

    One primitive: the body is one object with one material, drawn in one call. Rigid weights:
    each proxy is a closed solid whose vertices lie only on its ends and faces (a cylinder is
    two rings), so blending vertices near a joint would shear a whole segment, not smooth a seam.
    """
    # Split at sharp edges (box corners, cylinder caps) so each face there gets its own normal.
    shaded = [(j, mesh.smooth_shaded) for j, mesh in placed]
    positions = np.concatenate([mesh.vertices for _, mesh in shaded]).astype("<f4")
    normals = np.concatenate([mesh.vertex_normals for _, mesh in shaded])
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype("<f4")
    starts = np.cumsum([0] + [len(mesh.vertices) for _, mesh in shaded])
    indices = np.concatenate(
        [mesh.faces + start for (_, mesh), start in zip(shaded, starts[:-1], strict=True)]
    ).ravel()
    vertex_joint = np.repeat([j for j, _ in shaded], np.diff(starts))
    joints = np.zeros((len(positions), 4), dtype="u1" if n_joints <= 256 else "<u2")
    joints[:, 0] = vertex_joint
    weights = np.zeros((len(positions), 4), dtype="<f4")
    weights[:, 0] = 1.0
    attributes = {
        "POSITION": binary.add(positions, "VEC3", target=_ARRAY_BUFFER, with_bounds=True),
        "NORMAL": binary.add(normals, "VEC3", target=_ARRAY_BUFFER),
        "JOINTS_0": binary.add(joints, "VEC4", target=_ARRAY_BUFFER),
        "WEIGHTS_0": binary.add(weights, "VEC4", target=_ARRAY_BUFFER),
    }
    index_type = "<u2" if len(positions) <= 65535 else "<u4"  # 65535 itself is primitive restart
    primitive = {
        "attributes": attributes,
        "indices": binary.add(indices.astype(index_type), "SCALAR", target=_ELEMENT_ARRAY_BUFFER),
        "material": 0,
    }
    return {"name": "body", "primitives": [primitive]}


def _document(
    clip: Clip, name: str, proxies: Mapping[str, trimesh.Trimesh] | None, carried: RigMeshes | None = None
) -> tuple[dict, bytes]:
    """The glTF JSON (without its buffer's uri) and the binary buffer it describes; the body of
    ``proxies``, or a rig's ``carried`` meshes skinned at its bind matrices."""
    file_clip = to_file(clip, "y", 1.0)
    skeleton = file_clip.skeleton
    n_joints = len(skeleton.names)
    children: list[list[int]] = [[] for _ in range(n_joints)]
    for j, parent in enumerate(skeleton.parents[1:], start=1):
        children[parent].append(j)
    nodes = []
    for j, joint in enumerate(skeleton.names):
        node = {
            "name": joint,
            "translation": skeleton.offsets[j].tolist(),
            "rotation": skeleton.rest_rotations[j].tolist(),
        }  # glTF quaternions are xyzw too
        if children[j]:
            node["children"] = children[j]
        nodes.append(node)

    binary = _Binary()
    _, world_rest = rest_matrices(skeleton)
    bind = world_rest
    if carried is not None:
        carried = carried.reframed(R_WORLD_FILE["y"].T, 1.0)
        bind = world_rest.copy()
        bind[carried.joint_order(skeleton.names)] = carried.bind
    # Column-major 4x4 matrices: the transpose of each, flattened row by row.
    inverse_bind = np.swapaxes(np.linalg.inv(bind), -1, -2).reshape(n_joints, 16).astype("<f4")
    skin = {
        "joints": list(range(n_joints)),
        "skeleton": 0,
        "inverseBindMatrices": binary.add(inverse_bind, "MAT4"),
    }
    document = {
        "asset": {"version": "2.0", "generator": "physcap exporters.gltf"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": nodes,
        "skins": [skin],
        "animations": [
            _animation(
                binary, clip.times, name, list(range(n_joints)), file_clip.root_positions, file_clip.rotations
            )
        ],
    }
    if proxies:
        placed = proxies_in_bind_pose(proxies, skeleton.names, world_rest, R_WORLD_FILE["y"].T, 1.0)
        # A skinned mesh's node is a root without a transform: glTF ignores both for it.
        document["nodes"].append({"name": "body", "mesh": 0, "skin": 0})
        document["scenes"][0]["nodes"].append(n_joints)
        document["meshes"] = [_body_mesh(binary, placed, n_joints)]
        document["materials"] = [_BODY_MATERIAL]
    elif carried is not None:
        _add_carried(document, binary, carried, carried.joint_order(skeleton.names), n_joints)
    document.update(
        accessors=binary.accessors, bufferViews=binary.views, buffers=[{"byteLength": binary.length}]
    )
    return document, binary.buffer()


def _add_carried(document: dict, binary: _Binary, carried: RigMeshes, order: NDArray, n_joints: int) -> None:
    """A rig's meshes (in the glTF frame), each on a node of its own using the skin, influences in
    sets of four (JOINTS_n/WEIGHTS_n), with their base colour materials, images in the buffer."""
    document["images"] = [
        {"name": image.name, "bufferView": binary.view(image.data), "mimeType": _MIME_TYPES[image.suffix]}
        for image in carried.images
    ]
    document["textures"] = [{"source": k} for k in range(len(carried.images))]
    document["materials"] = []
    for material in carried.materials:
        pbr: dict[str, object] = {"baseColorFactor": list(material.base_color), "metallicFactor": 0.0}
        if material.image is not None:
            pbr["baseColorTexture"] = {"index": material.image}
        document["materials"].append({"name": material.name, "pbrMetallicRoughness": pbr})
    document["meshes"] = []
    for mesh in carried.meshes:
        attributes = {
            "POSITION": binary.add(mesh.points.astype("<f4"), "VEC3", target=_ARRAY_BUFFER, with_bounds=True)
        }
        if mesh.normals is not None:
            normals = mesh.normals / np.linalg.norm(mesh.normals, axis=1, keepdims=True)
            attributes["NORMAL"] = binary.add(normals.astype("<f4"), "VEC3", target=_ARRAY_BUFFER)
        if mesh.uvs is not None:
            uv = np.stack([mesh.uvs[:, 0], 1.0 - mesh.uvs[:, 1]], axis=1)  # glTF's v runs down the image
            attributes["TEXCOORD_0"] = binary.add(uv.astype("<f4"), "VEC2", target=_ARRAY_BUFFER)
        sets = -(-mesh.joints.shape[1] // 4)
        joints = np.zeros((len(mesh.points), 4 * sets), dtype="u1" if n_joints <= 256 else "<u2")
        weights = np.zeros((len(mesh.points), 4 * sets), dtype="<f4")
        joints[:, : mesh.joints.shape[1]] = np.where(mesh.weights > 0.0, order[mesh.joints], 0)
        weights[:, : mesh.joints.shape[1]] = mesh.weights
        for k in range(sets):
            attributes[f"JOINTS_{k}"] = binary.add(joints[:, 4 * k : 4 * k + 4], "VEC4", target=_ARRAY_BUFFER)
            attributes[f"WEIGHTS_{k}"] = binary.add(
                weights[:, 4 * k : 4 * k + 4], "VEC4", target=_ARRAY_BUFFER
            )
        index_type = "<u2" if len(mesh.points) <= 65535 else "<u4"
        primitive: dict[str, object] = {
            "attributes": attributes,
            "indices": binary.add(
                mesh.faces.ravel().astype(index_type), "SCALAR", target=_ELEMENT_ARRAY_BUFFER
            ),
        }
        if mesh.material is not None:
            primitive["material"] = mesh.material
        document["nodes"].append({"name": mesh.name, "mesh": len(document["meshes"]), "skin": 0})
        document["scenes"][0]["nodes"].append(len(document["nodes"]) - 1)
        document["meshes"].append({"name": mesh.name, "primitives": [primitive]})
    for kind in ("images", "textures", "materials", "meshes"):
        if not document[kind]:  # glTF has no empty arrays
            del document[kind]


def _animation(
    binary: _Binary,
    clip_times: FloatArray,
    name: str,
    joint_nodes: list[int],
    root_translations: FloatArray,
    rotations: FloatArray,
) -> dict:
    """One animation, LINEAR, keyed at the times ``timing.frame_timing`` gives: the
    translation (F, 3) of the root's node ``joint_nodes[0]`` and the rotation (F, J, 4) of every
    joint's node, in the nodes' own frames; its ``extras.physcap`` state the rate and the start."""
    timing = frame_timing(clip_times)
    times = binary.add(timing.elapsed().astype("<f4"), "SCALAR", with_bounds=True)
    samplers = [
        {
            "input": times,
            "output": binary.add(root_translations.astype("<f4"), "VEC3"),
            "interpolation": "LINEAR",
        }
    ]
    channels = [{"sampler": 0, "target": {"node": joint_nodes[0], "path": "translation"}}]
    for j, node in enumerate(joint_nodes):
        channels.append({"sampler": len(samplers), "target": {"node": node, "path": "rotation"}})
        samplers.append(
            {
                "input": times,
                "output": binary.add(rotations[:, j].astype("<f4"), "VEC4"),
                "interpolation": "LINEAR",
            }
        )
    stated = {
        "frameRate": timing.fps,
        "frameRateExact": None
        if timing.exact is None
        else {"numerator": timing.exact.numerator, "denominator": timing.exact.denominator},
        # glTF animations start at zero: the source's start time is kept for round trips.
        "startTime": float(timing.seconds[0]),
    }
    return {"name": name, "samplers": samplers, "channels": channels, "extras": {"physcap": stated}}


def _rig_document(clip: Clip, rig: Path, name: str) -> tuple[dict, bytes]:
    """A copy of the rig file's document with the clip's animation first among its animations,
    its channels on the rig's own joint nodes; every buffer and image of the rig in one buffer."""
    rig = Path(rig)
    data, resource = _file(rig)
    try:
        document, glb_bin = _split(data)
        return _animate_rig(document, _Buffers(document, glb_bin, resource), resource, clip, name)
    except FormatError as exc:
        raise FormatError(f"rig {rig}: {exc}") from exc
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"rig {rig}: malformed glTF ({type(exc).__name__}: {exc})") from exc


def _animate_rig(
    document: dict, buffers: _Buffers, resource: Callable[[str], bytes], clip: Clip, name: str
) -> tuple[dict, bytes]:
    for kind in ("buffers", "bufferViews"):
        if any("extensions" in item for item in document.get(kind, [])):
            raise FormatError(f"its {kind} use extensions, which cannot be carried into one buffer")
    binary = _Binary(document.setdefault("accessors", []), document.setdefault("bufferViews", []))
    starts = [binary.raw(buffer) for buffer in buffers.buffers]
    for view in binary.views:
        view["byteOffset"] = view.get("byteOffset", 0) + starts[view["buffer"]]
        view["buffer"] = 0
    for image in document.get("images", []):  # into the buffer too: the copy stands on its own
        if "uri" in image:
            content, mime_type = _image(image.pop("uri"), resource)
            image.update(bufferView=binary.view(content), mimeType=image.get("mimeType", mime_type))

    nodes = document["nodes"]
    order, names, _, above = _skeleton_nodes(document)
    if sorted(names) != sorted(clip.skeleton.names):
        raise FormatError(
            f"its skin's joints ({len(names)}) are not the clip's ({len(clip.skeleton.names)}): "
            "retarget onto this rig first"
        )
    node_of = dict(zip(names, order, strict=True))
    joint_nodes = [node_of[joint] for joint in clip.skeleton.names]
    for node in joint_nodes:
        translation, rotation = _rigid(_node_matrix(nodes[node]), f"joint {nodes[node].get('name')!r}")
        if "matrix" in nodes[node]:  # an animated node holds TRS, not a matrix: the same transform
            del nodes[node]["matrix"]
            nodes[node].update(translation=translation.tolist(), rotation=rotation.tolist())
    file_clip = to_file(clip, "y", 1.0)
    root = np.tile(np.eye(4), (clip.n_frames, 1, 1))
    root[:, :3, :3] = Rotation.from_quat(file_clip.rotations[:, 0]).as_matrix()
    root[:, :3, 3] = file_clip.root_positions
    root = np.linalg.inv(above) @ root  # the root node's own transform, under the nodes above it
    rotations = np.array(file_clip.rotations)
    rotations[:, 0] = _continuous(Rotation.from_matrix(root[:, :3, :3]).as_quat())
    document["animations"] = [
        _animation(binary, clip.times, name, joint_nodes, root[:, :3, 3], rotations),
        *document.get("animations", []),
    ]
    document["buffers"] = [{"byteLength": binary.length}]
    return document, binary.buffer()


def _continuous(quat_xyzw: FloatArray) -> FloatArray:
    """The same rotations (F, 4) with each quaternion's sign chosen nearest the one before."""
    flips = np.cumprod(np.where(np.sum(quat_xyzw[1:] * quat_xyzw[:-1], axis=1) < 0.0, -1.0, 1.0))
    out = quat_xyzw.copy()
    out[1:] *= flips[:, None]
    return out


def _image(uri: str, resource: Callable[[str], bytes]) -> tuple[bytes, str]:
    """An image's bytes and MIME type, from a data URI or a file beside the document."""
    if uri.startswith("data:"):
        header, _, payload = uri.partition(",")
        return base64.b64decode(payload), header[5:].split(";")[0]
    mime_type = _IMAGE_TYPES.get(Path(unquote(uri)).suffix.lower())
    if mime_type is None:
        raise FormatError(f"image {uri!r}: not a glTF image type ({', '.join(_IMAGE_TYPES)})")
    return resource(unquote(uri)), mime_type


def _document_for(
    clip: Clip, name: str, proxies: Mapping[str, trimesh.Trimesh] | None, rig: Path | None
) -> tuple[dict, bytes]:
    if rig is None:
        return _document(clip, name, proxies)
    if proxies:
        raise ConfigError("give proxies or a rig, not both: a rig brings its own meshes")
    if Path(rig).suffix.lower() not in GLTF_RIGS:  # another format's rig: its meshes carried
        carried = read_rig_meshes(rig)
        if sorted(carried.joint_names) != sorted(clip.skeleton.names):
            raise FormatError(
                f"rig {rig}: its skeleton's joints ({len(carried.joint_names)}) are not the clip's "
                f"({len(clip.skeleton.names)}): retarget onto this rig first"
            )
        return _document(clip, name, None, carried)
    return _rig_document(clip, rig, name)


def dumps_gltf(
    clip: Clip,
    *,
    name: str = "animation",
    proxies: Mapping[str, trimesh.Trimesh] | None = None,
    rig: Path | None = None,
) -> dict[str, bytes]:
    """The clip as ``{name}.gltf`` JSON and its ``{name}.bin`` buffer: {".gltf": .., ".bin": ..}.
    ``proxies``: body meshes in link frames keyed by joint name, skinned to their joints.
    ``rig``: a .gltf/.glb file whose skin's joints are the clip's (a clip retargeted onto it):
    written is a copy of it, its meshes, skins, materials, textures and images as they are,
    with the clip's animation added first, on its own joint nodes."""
    document, buffer = _document_for(clip, name, proxies, rig)
    document["buffers"][0]["uri"] = quote(f"{name}.bin")
    return {".gltf": json_text(document, "glTF", indent=1).encode(), ".bin": buffer}


def dumps_glb(
    clip: Clip,
    *,
    name: str = "animation",
    proxies: Mapping[str, trimesh.Trimesh] | None = None,
    rig: Path | None = None,
) -> bytes:
    """The clip as one binary ``.glb`` file (options as ``dumps_gltf``)."""
    document, buffer = _document_for(clip, name, proxies, rig)
    text = json_text(document, "glTF", separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned: JSON pads with spaces (the
    length = 12 + 8 + len(text) + 8 + len(buffer)  # binary chunk's views are padded with zeros)
    return (
        struct.pack("<III", _GLB_MAGIC, 2, length)
        + struct.pack("<II", len(text), _JSON_CHUNK)
        + text
        + struct.pack("<II", len(buffer), _BIN_CHUNK)
        + buffer
    )


# -- reading -------------------------------------------------------------------------------


def _split_glb(data: bytes) -> tuple[dict, bytes | None]:
    """The JSON document and the binary chunk (if any) of a GLB file."""
    if len(data) < 20:
        raise FormatError("GLB: too short")
    magic, version, length = struct.unpack_from("<III", data)
    if magic != _GLB_MAGIC or version != 2:
        raise FormatError("not a glTF 2.0 binary file (bad magic or version)")
    chunks: dict[int, bytes] = {}
    offset = 12
    while offset + 8 <= min(length, len(data)):
        size, kind = struct.unpack_from("<II", data, offset)
        chunks.setdefault(kind, data[offset + 8 : offset + 8 + size])
        offset += 8 + size
    if _JSON_CHUNK not in chunks:
        raise FormatError("GLB: no JSON chunk")
    return _json(chunks[_JSON_CHUNK]), chunks.get(_BIN_CHUNK)


def _split(data: bytes) -> tuple[dict, bytes | None]:
    """The JSON document of a ``.glb`` or ``.gltf`` file's bytes and its binary chunk (if any)."""
    return _split_glb(data) if data[:4] == struct.pack("<I", _GLB_MAGIC) else (_json(data), None)


def _json(data: bytes) -> dict:
    try:
        document = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"glTF: not JSON: {exc}") from exc
    if (
        not isinstance(document, dict)
        or str(document.get("asset", {}).get("version", "")).split(".")[0] != "2"
    ):
        raise FormatError("not a glTF 2.0 document (asset.version is not 2.x)")
    return document


class _Buffers:
    """Typed views of a document's accessors."""

    def __init__(self, document: dict, glb_bin: bytes | None, resource: Callable[[str], bytes]) -> None:
        self.document = document
        self.buffers: list[bytes] = []
        for i, buffer in enumerate(document.get("buffers", [])):
            uri = buffer.get("uri")
            if uri is None:
                if glb_bin is None:
                    raise FormatError(f"buffer {i} has no uri and there is no GLB binary chunk")
                self.buffers.append(glb_bin)
            elif uri.startswith("data:"):
                self.buffers.append(base64.b64decode(uri.partition(",")[2]))
            else:
                self.buffers.append(resource(unquote(uri)))

    def read(self, index: int) -> FloatArray:
        """Accessor ``index`` as float64 (count, width); float accessors only."""
        if self.document["accessors"][index].get("componentType") != _FLOAT:
            raise FormatError(f"accessor {index}: only float accessors are read here")
        return self.elements(index).astype(np.float64)

    def elements(self, index: int) -> NDArray:
        """Accessor ``index`` (count, width) in its own component type, or as float64 in 0..1
        (-1..1 signed) where it is normalized; dense accessors only."""
        accessor = self.document["accessors"][index]
        if "sparse" in accessor or "bufferView" not in accessor:
            raise FormatError(f"accessor {index}: only dense accessors are read")
        dtype = np.dtype(_COMPONENT_DTYPES[accessor["componentType"]])
        width = _WIDTH[accessor["type"]]
        count = accessor["count"]
        view = self.document["bufferViews"][accessor["bufferView"]]
        start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
        stride = view.get("byteStride", dtype.itemsize * width)
        raw = self.buffers[view["buffer"]]
        end = start + stride * (count - 1) + dtype.itemsize * width
        if end > len(raw):
            raise FormatError(f"accessor {index} runs past the end of its buffer")
        rows = np.ndarray(
            (count, width), dtype=dtype, buffer=raw, offset=start, strides=(stride, dtype.itemsize)
        )
        if accessor.get("normalized") and dtype.kind in "iu":
            return np.maximum(rows / np.iinfo(dtype).max, -1.0)
        return rows.copy()


def _node_matrix(node: Mapping) -> FloatArray:
    """A node's local transform (4, 4) from its matrix or its TRS."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(node.get("rotation", [0, 0, 0, 1])).as_matrix() * np.array(
        node.get("scale", [1, 1, 1])
    )
    T[:3, 3] = node.get("translation", [0, 0, 0])
    return T


def _rigid(T: FloatArray, what: str) -> tuple[FloatArray, FloatArray]:
    scales = np.linalg.norm(T[:3, :3], axis=0)
    if np.any(np.abs(scales - 1.0) > 1e-4):
        raise FormatError(f"{what} is scaled; a Clip holds rigid joints only")
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def _sample(
    times: FloatArray, key_times: FloatArray, values: FloatArray, path: str, interpolation: str
) -> FloatArray:
    """Channel values at ``times``, from keys (CUBICSPLINE keys taken without their tangents)."""
    if interpolation == "CUBICSPLINE":
        values = values[1::3]
    if len(key_times) == len(times) and np.allclose(key_times, times, atol=1e-6):
        return values
    if interpolation == "STEP" or len(key_times) == 1:
        return values[np.clip(np.searchsorted(key_times, times, side="right") - 1, 0, len(values) - 1)]
    clamped = np.clip(times, key_times[0], key_times[-1])
    if path == "rotation":
        return Slerp(key_times, Rotation.from_quat(values))(clamped).as_quat()
    return np.stack([np.interp(clamped, key_times, values[:, k]) for k in range(values.shape[1])], axis=1)


def loads(data: bytes, *, resource: Callable[[str], bytes] | None = None) -> Clip:
    """Parse a ``.glb`` file or ``.gltf`` JSON; ``resource(uri)`` returns external buffers."""
    document, glb_bin = _split(data)

    def missing(uri: str) -> bytes:
        raise FormatError(f"glTF refers to the external buffer {uri!r}; read the file with gltf.read")

    try:
        return _parse(document, _Buffers(document, glb_bin, resource or missing))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"glTF: malformed document ({type(exc).__name__}: {exc})") from exc


def _skeleton_nodes(document: dict) -> tuple[list[int], tuple[str, ...], tuple[int, ...], FloatArray]:
    """The first skin's joints as a Skeleton's: their nodes depth-first from the root (parents
    before children), names and parent indices, and the transform (4, 4) of the nodes above
    the root, which moves all of it."""
    if not document.get("skins"):
        raise FormatError("glTF has no skin: there is no skeleton to read")
    nodes = document["nodes"]
    skin_joints = [int(j) for j in document["skins"][0]["joints"]]
    node_parent = {child: i for i, node in enumerate(nodes) for child in node.get("children", [])}
    in_skin = set(skin_joints)
    roots = [j for j in skin_joints if node_parent.get(j) not in in_skin]
    if len(roots) != 1:
        raise FormatError(f"the skin's joints form {len(roots)} trees; a Skeleton has one root")
    order: list[int] = []
    stack = roots[:]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed([c for c in nodes[j].get("children", []) if c in in_skin]))
    index = {node: k for k, node in enumerate(order)}
    names = tuple(nodes[j].get("name") or f"joint_{j}" for j in order)
    parents = tuple(-1 if k == 0 else index[node_parent[j]] for k, j in enumerate(order))
    above = np.eye(4)
    ancestor = node_parent.get(order[0])
    while ancestor is not None:
        above = _node_matrix(nodes[ancestor]) @ above
        ancestor = node_parent.get(ancestor)
    _rigid(above, "the skeleton's parent node")
    return order, names, parents, above


def _parse(document: dict, buffers: _Buffers) -> Clip:
    nodes = document["nodes"]
    order, names, parents, above = _skeleton_nodes(document)
    index = {node: k for k, node in enumerate(order)}

    rest = [_rigid(_node_matrix(nodes[j]), f"joint {names[k]!r}") for k, j in enumerate(order)]
    offsets = np.array([t for t, _ in rest])
    rest_rotations = np.array([r for _, r in rest])

    animation = (document.get("animations") or [None])[0]
    channels = []
    if animation is not None:
        channels = [
            c
            for c in animation["channels"]
            if c["target"].get("node") in index and c["target"]["path"] in ("translation", "rotation")
        ]
    samplers = [animation["samplers"][c["sampler"]] for c in channels]
    key_times = [buffers.read(sampler["input"])[:, 0] for sampler in samplers]
    times = max(key_times, key=len) if channels else np.zeros(1)  # the finest time line
    n_frames = len(times)
    translations = np.broadcast_to(offsets, (n_frames, len(order), 3)).copy()
    rotations = np.broadcast_to(rest_rotations, (n_frames, len(order), 4)).copy()
    for channel, sampler, keys in zip(channels, samplers, key_times):
        k, path = index[channel["target"]["node"]], channel["target"]["path"]
        values = _sample(
            times, keys, buffers.read(sampler["output"]), path, sampler.get("interpolation", "LINEAR")
        )
        (translations if path == "translation" else rotations)[:, k] = values
    rotations /= np.linalg.norm(rotations, axis=-1, keepdims=True)  # float32 keys: renormalise

    root = np.tile(np.eye(4), (n_frames, 1, 1))
    root[:, :3, :3] = Rotation.from_quat(rotations[:, 0]).as_matrix()
    root[:, :3, 3] = translations[:, 0]
    root = above @ root
    rotations[:, 0] = Rotation.from_matrix(root[:, :3, :3]).as_quat()
    offsets[1:] = np.median(translations[:, 1:], axis=0)
    # Files written before the animation's extras held it kept the start time in the document's.
    start = _stated(animation).get("startTime", _stated(document).get("startTime", 0.0))
    file_clip = Clip(
        skeleton=Skeleton(names, parents, offsets, rest_rotations),
        times=start + _on_stated_frames(times, animation),
        root_positions=root[:, :3, 3],
        rotations=rotations,
    )
    return from_file(file_clip, "y", 1.0)


def _stated(item: Mapping | None) -> Mapping:
    """What we wrote in an object's ``extras.physcap`` (empty where it holds none)."""
    extras = (item or {}).get("extras")
    stated = extras.get("physcap") if isinstance(extras, Mapping) else None
    return stated if isinstance(stated, Mapping) else {}


def _on_stated_frames(elapsed: FloatArray, animation: Mapping | None) -> FloatArray:
    """Key times (after the first) put back on whole frames of the rate the animation states
    (``extras.physcap``: ``frameRateExact``, else ``frameRate``) where every key lies within
    ``GRID_TOLERANCE`` frames of one, so float32 keys read as the times written; else as they are."""
    stated = _stated(animation)
    exact = stated.get("frameRateExact")
    rate = (exact["numerator"], exact["denominator"]) if exact else (stated.get("frameRate"), 1)
    if rate[0] is None:
        return elapsed
    if not all(isinstance(n, int | float) and math.isfinite(n) and n > 0 for n in rate):
        raise FormatError(f"glTF: the animation's stated frame rate {stated} is not a positive number")
    frames = elapsed * rate[0] / rate[1]
    whole = np.rint(frames)
    if np.abs(frames - whole).max() > GRID_TOLERANCE:
        return elapsed
    return whole * rate[1] / rate[0]


def _file(path: Path) -> tuple[bytes, Callable[[str], bytes]]:
    """A glTF file's bytes and a reader of the files its URIs name beside it."""

    def resource(uri: str) -> bytes:
        try:
            return (path.parent / uri).read_bytes()
        except OSError as exc:
            raise FormatError(f"cannot read {uri!r}, which it refers to: {exc.strerror}") from exc

    try:
        return path.read_bytes(), resource
    except OSError as exc:
        raise FormatError(f"cannot read {path}: {exc.strerror}") from exc


def read(path: Path) -> Clip:
    """Read a ``.gltf`` (with its external buffers beside it) or ``.glb`` file."""
    path = Path(path)
    data, resource = _file(path)
    try:
        return loads(data, resource=resource)
    except FormatError as exc:
        raise FormatError(f"{path}: {exc}") from exc


# -- a rig's meshes, for other formats ---------------------------------------------------------

_CARRIED_IMAGES = {"image/png": ".png", "image/jpeg": ".jpg"}  # what USD and FBX readers all take
_MIME_TYPES = {suffix: mime_type for mime_type, suffix in _CARRIED_IMAGES.items()}


def read_meshes(path: Path) -> RigMeshes:
    """The meshes a ``.gltf``/``.glb`` rig skins to its first skin (the skeleton ``read`` reads),
    with their base colour materials and images, in our world (``meshes.RigMeshes``): for
    writing the rig's character in another format. Positions, normals, the base colour
    texture's UV set, every JOINTS_n/WEIGHTS_n set and the base colour (factor and texture) are
    carried; other material maps and vertex colours are not. A mesh node not skinned to that
    skin, a primitive that is not triangles, morph targets or an image that is not PNG or JPEG
    raise a FormatError naming it: nothing is carried wrong."""
    path = Path(path)
    data, resource = _file(path)
    try:
        document, glb_bin = _split(data)
        return _rig_meshes(document, _Buffers(document, glb_bin, resource), resource)
    except FormatError as exc:
        raise FormatError(f"rig {path}: {exc}") from exc
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"rig {path}: malformed glTF ({type(exc).__name__}: {exc})") from exc


def _rig_meshes(document: dict, buffers: _Buffers, resource: Callable[[str], bytes]) -> RigMeshes:
    order, names, _, _ = _skeleton_nodes(document)
    skin = document["skins"][0]
    name_of = dict(zip(order, names, strict=True))
    joint_names = tuple(name_of[int(j)] for j in skin["joints"])
    if "inverseBindMatrices" in skin:
        inverse_bind = np.swapaxes(buffers.read(skin["inverseBindMatrices"]).reshape(-1, 4, 4), -1, -2)
    else:  # glTF's default: identities
        inverse_bind = np.tile(np.eye(4), (len(joint_names), 1, 1))
    images: dict[int, int] = {}  # glTF image -> our image
    carried: list[Image] = []
    materials = []
    for k, material in enumerate(document.get("materials", [])):
        pbr = material.get("pbrMetallicRoughness", {})
        texture = pbr.get("baseColorTexture")
        image = None
        if texture is not None:
            source = document["textures"][texture["index"]].get("source")
            if source is None:
                raise FormatError(f"material {k}'s base colour texture has no PNG or JPEG source image")
            if source not in images:
                images[source] = len(carried)
                carried.append(_carried_image(document, buffers, resource, source))
            image = images[source]
        color = tuple(float(c) for c in pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)))
        materials.append(Material(material.get("name") or f"material_{k}", color, image))  # type: ignore[arg-type]
    meshes = []
    for node in document["nodes"]:
        if "mesh" not in node:
            continue
        mesh = document["meshes"][node["mesh"]]
        label = mesh.get("name") or node.get("name") or f"mesh_{node['mesh']}"
        if node.get("skin") != 0:
            raise FormatError(
                f"mesh {label!r} is not skinned to the rig's skin: only skinned meshes are carried "
                "into another format (write .glb to keep it)"
            )
        if "weights" in mesh or any("targets" in p for p in mesh["primitives"]):
            raise FormatError(f"mesh {label!r} has morph targets, which only glTF output carries")
        for k, primitive in enumerate(mesh["primitives"]):
            part = label if len(mesh["primitives"]) == 1 else f"{label}_{k}"
            meshes.append(_skinned_primitive(document, buffers, primitive, part, len(joint_names)))
    in_file = RigMeshes(
        joint_names, np.linalg.inv(inverse_bind), tuple(meshes), tuple(materials), tuple(carried)
    )
    return in_file.reframed(R_WORLD_FILE["y"], 1.0)


def _skinned_primitive(
    document: dict, buffers: _Buffers, primitive: dict, name: str, n_joints: int
) -> SkinnedMesh:
    if primitive.get("mode", 4) != 4:
        raise FormatError(f"mesh {name!r}: primitive mode {primitive['mode']} is not triangles (4)")
    attributes = primitive["attributes"]
    points = buffers.read(attributes["POSITION"])
    sets = range(sum(1 for key in attributes if key.startswith("JOINTS_")))
    if not sets:
        raise FormatError(f"mesh {name!r} has no JOINTS_0: it is not skinned")
    joints = np.concatenate([buffers.elements(attributes[f"JOINTS_{s}"]) for s in sets], axis=1)
    weights = np.concatenate([buffers.elements(attributes[f"WEIGHTS_{s}"]) for s in sets], axis=1)
    if joints.max() >= n_joints:
        raise FormatError(f"mesh {name!r}: a joint index is past the skin's {n_joints} joints")
    if "indices" in primitive:
        faces = buffers.elements(primitive["indices"]).astype(np.int64).reshape(-1, 3)
    else:
        faces = np.arange(len(points)).reshape(-1, 3)
    material = primitive.get("material")
    uvs = None
    if material is not None:
        texture = document["materials"][material].get("pbrMetallicRoughness", {}).get("baseColorTexture")
        uv_set = f"TEXCOORD_{texture.get('texCoord', 0)}" if texture else None
        if uv_set in attributes:
            uv = buffers.elements(attributes[uv_set]).astype(np.float64)
            uvs = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # glTF's v runs down the image
    return SkinnedMesh(
        name=name,
        points=points,
        faces=faces,
        joints=joints.astype(np.int64),
        weights=weights.astype(np.float64),
        normals=buffers.read(attributes["NORMAL"]) if "NORMAL" in attributes else None,
        uvs=uvs,
        material=material,
    )


def _carried_image(document: dict, buffers: _Buffers, resource: Callable[[str], bytes], index: int) -> Image:
    image = document["images"][index]
    if "uri" in image:
        data, mime_type = _image(image["uri"], resource)
        from_file = not image["uri"].startswith("data:")
        name = image.get("name") or (Path(unquote(image["uri"])).stem if from_file else f"image_{index}")
    else:
        view = document["bufferViews"][image["bufferView"]]
        start = view.get("byteOffset", 0)
        data = buffers.buffers[view["buffer"]][start : start + view["byteLength"]]
        mime_type, name = image.get("mimeType"), image.get("name") or f"image_{index}"
    if mime_type not in _CARRIED_IMAGES:
        raise FormatError(f"image {name!r} is {mime_type}: only PNG and JPEG are carried into other formats")
    return Image(name, data, _CARRIED_IMAGES[mime_type])
