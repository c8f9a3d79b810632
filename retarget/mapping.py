"""Which rig joint plays each link of the physics skeleton.

A ``JointMap`` maps the physics skeleton's link names (``LINKS``: pelvis, abdomen, thorax, head,
l_clavicle, l_upper_arm, ..., r_toes) to joint names of a rig. Presets for common naming
conventions ship in ``retarget/presets/*.toml`` (``PRESETS``); a custom map is a TOML or JSON
file with the same ``[map]`` table (``link = "RigJoint"``). ``suggest_mapping`` proposes a map
for a rig by matching its joint names against the presets, ignoring case and namespaces such
as ``mixamorig:``, and then by keywords.

A link may be left out of a map only when it is optional (``OPTIONAL``: thorax, clavicles,
toes); a map naming a joint that the rig lacks, or lacking a required link, raises a
``RetargetError`` naming what is missing. Nothing is ever filled in silently.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache, lru_cache
from importlib import resources
from pathlib import Path

from physcap.errors import RetargetError

from .rig import Rig

LINKS: tuple[str, ...] = (
    "pelvis",
    "abdomen",
    "thorax",
    "head",
    "l_clavicle",
    "l_upper_arm",
    "l_forearm",
    "l_hand",
    "r_clavicle",
    "r_upper_arm",
    "r_forearm",
    "r_hand",
    "l_thigh",
    "l_shank",
    "l_foot",
    "l_toes",
    "r_thigh",
    "r_shank",
    "r_foot",
    "r_toes",
)
OPTIONAL: frozenset[str] = frozenset({"thorax", "l_clavicle", "r_clavicle", "l_toes", "r_toes"})
REQUIRED: tuple[str, ...] = tuple(link for link in LINKS if link not in OPTIONAL)
# The link whose joint ends each link's bone (its direction at rest); None: a leaf.
NEXT_LINK: dict[str, str | None] = {
    "pelvis": "abdomen",
    "abdomen": "thorax",
    "thorax": "head",
    "head": None,
    **{
        f"{s}_{a}": b
        for s in "lr"
        for a, b in (
            ("clavicle", f"{s}_upper_arm"),
            ("upper_arm", f"{s}_forearm"),
            ("forearm", f"{s}_hand"),
            ("hand", None),
            ("thigh", f"{s}_shank"),
            ("shank", f"{s}_foot"),
            ("foot", f"{s}_toes"),
            ("toes", None),
        )
    },
}


@dataclass(frozen=True)
class JointMap:
    """Physics link name -> rig joint name; ``hierarchy`` (joint -> parent, "" for the root) is
    the convention's reference hierarchy, present for presets."""

    name: str
    joints: Mapping[str, str]
    hierarchy: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.joints) - set(LINKS))
        if unknown:
            raise RetargetError(
                f"map {self.name!r}: {', '.join(unknown)} are not physics links ({', '.join(LINKS)})"
            )
        missing = [link for link in REQUIRED if link not in self.joints]
        if missing:
            raise RetargetError(f"map {self.name!r} lacks the required links {', '.join(missing)}")
        used: dict[str, str] = {}
        for link, joint in self.joints.items():
            if not isinstance(joint, str) or not joint:
                raise RetargetError(f"map {self.name!r}: link {link!r} needs a joint name")
            if joint in used:
                raise RetargetError(
                    f"map {self.name!r}: joint {joint!r} is mapped to both {used[joint]} and {link}"
                )
            used[joint] = link

    def check(self, rig: Rig) -> None:
        """Raise a RetargetError naming every mapped joint that ``rig`` lacks."""
        names = set(rig.names)
        missing = [f"{link} -> {joint!r}" for link, joint in self.joints.items() if joint not in names]
        if missing:
            raise RetargetError(
                f"rig {rig.name!r} lacks joints that map {self.name!r} names: {', '.join(missing)}"
            )


def _parse(data: Mapping[str, object], name: str) -> JointMap:
    table = data.get("map")
    if not isinstance(table, Mapping):
        raise RetargetError(f'map {name!r} needs a [map] table of link = "joint"')
    hierarchy = data.get("hierarchy", {})
    if not isinstance(hierarchy, Mapping):
        raise RetargetError(f'map {name!r}: [hierarchy] must be a table of joint = "parent"')
    return JointMap(str(data.get("name", name)), dict(table), dict(hierarchy))


def _preset_names() -> tuple[str, ...]:
    folder = resources.files("physcap.retarget") / "presets"
    return tuple(sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml")))


PRESETS: tuple[str, ...] = _preset_names()


@cache
def preset(name: str) -> JointMap:
    """A shipped preset by name (``PRESETS``); read once per process."""
    if name not in PRESETS:
        raise RetargetError(f"no mapping preset {name!r}; presets: {', '.join(PRESETS)}")
    text = (resources.files("physcap.retarget") / "presets" / f"{name}.toml").read_text()
    return _parse(tomllib.loads(text), name)


def load_mapping(spec: str | Path) -> JointMap:
    """A preset name, or a custom map file (``.toml`` or ``.json`` with a ``map`` table)."""
    if isinstance(spec, str) and spec in PRESETS:
        return preset(spec)
    path = Path(spec)
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except OSError as exc:
        raise RetargetError(
            f"cannot read map {path}: {exc.strerror} (presets: {', '.join(PRESETS)})"
        ) from exc
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise RetargetError(f"map {path}: {exc}") from exc
    if not isinstance(data, Mapping):
        raise RetargetError(f"map {path}: expected a table")
    return _parse(data, path.stem)


@lru_cache(maxsize=4096)  # the same few hundred names, many times per suggested map
def _normalise(joint: str) -> str:
    """Lower case, without a namespace (``mixamorig:``, ``Armature|``) or separators."""
    return re.sub(r"[^a-z0-9]", "", re.split(r"[:|]", joint)[-1].lower())


# Keyword fallback for rigs outside the presets: part -> name stems, most specific first.
_LIMB_WORDS: dict[str, tuple[str, ...]] = {
    "clavicle": ("clavicle", "collar", "shoulder"),
    "upper_arm": ("upperarm", "uparm", "arm", "humerus"),
    "forearm": ("forearm", "lowerarm", "elbow"),
    "hand": ("hand", "wrist"),
    "thigh": ("upperleg", "upleg", "thigh", "femur", "hip"),
    "shank": ("lowerleg", "calf", "shin", "knee", "leg"),
    "foot": ("foot", "ankle"),
    "toes": ("toebase", "toes", "toe", "ball"),
}
_SIDE = {
    "l": re.compile(r"^(left|l)(?=[a-z0-9])|(left|l)$"),
    "r": re.compile(r"^(right|r)(?=[a-z0-9])|(right|r)$"),
}


def _by_keywords(rig: Rig) -> dict[str, str]:
    joints: dict[str, str] = {}
    taken: set[str] = set()
    for side, pattern in _SIDE.items():
        sided = {}
        for joint in rig.names:
            words = re.sub(r"[^a-z0-9_]", "", re.split(r"[:|]", joint)[-1].lower()).replace("_", "")
            stripped = pattern.sub("", words, count=1)
            if stripped != words:
                sided[joint] = stripped
        for part, stems in _LIMB_WORDS.items():
            for stem in stems:
                hit = next((j for j, rest in sided.items() if rest == stem and j not in taken), None)
                if hit is not None:
                    joints[f"{side}_{part}"] = hit
                    taken.add(hit)
                    break
    unsided = {j: _normalise(j) for j in rig.names if j not in taken}
    for link, stems in (
        ("pelvis", ("hips", "pelvis", "hip")),
        ("head", ("neck", "neck1", "head")),
        ("abdomen", ("spine", "spine01", "spine1", "lowerback", "chest")),
    ):
        hit = next((j for stem in stems for j, n in unsided.items() if n == stem and j not in taken), None)
        if hit is not None:
            joints[link] = hit
            taken.add(hit)
    return joints


def suggest_mapping(rig: Rig) -> JointMap:
    """A map for ``rig`` by name: the preset matching most links (ignoring case and namespaces),
    else keywords; raises a RetargetError listing the links no joint matched."""
    by_normal = {}
    for joint in rig.names:
        by_normal.setdefault(_normalise(joint), joint)
    best: tuple[int, int, str, dict[str, str]] | None = None
    for name in PRESETS:
        candidate = preset(name)
        joints = {
            link: by_normal[_normalise(j)]
            for link, j in candidate.joints.items()
            if _normalise(j) in by_normal
        }
        if any(link not in joints for link in REQUIRED):
            continue
        shared = sum(_normalise(j) in by_normal for j in candidate.hierarchy)
        score = (len(joints), shared, name, joints)
        if best is None or score[:2] > best[:2]:
            best = score
    if best is not None:
        return JointMap(f"suggested from preset {best[2]!r}", best[3])
    joints = _by_keywords(rig)
    missing = [link for link in REQUIRED if link not in joints]
    if missing:
        raise RetargetError(
            f"rig {rig.name!r}: no joint matches the required links {', '.join(missing)}; "
            'give a map file (link = "joint")'
        )
    return JointMap("suggested by keywords", joints)
