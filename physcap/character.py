"""The physics character shared by every stage, the retargeter and the exporters.

Configuration ``q`` (m = 43, Pinocchio order, ``nq == nv`` so ``qdot`` is its plain time
derivative):

- ``q[0:3]``: root (pelvis, midpoint of the hip joints) position in the world, metres;
- ``q[3:6]``: root orientation as intrinsic Z-Y-X Euler angles (yaw, pitch, roll), i.e.
  ``R = Rz(yaw) Ry(pitch) Rx(roll)``; it has a singularity at pitch = +-90 degrees;
- ``q[6:43]``: 37 revolute joint angles, ``Character.dof_names[6:]``.

The root is built as three world-aligned prismatic joints followed by three revolute
joints, so the root's linear velocity and acceleration are world-frame time derivatives.

Body frame at rest (q = 0 apart from the root height): x forward, y left, z up; every link
frame is parallel to the pelvis frame, so each joint axis below is given in that frame.
Every DoF is signed so that a positive angle is the anatomical motion in its name:
flexion, abduction (limbs) or bending to the left (trunk), internal rotation (limbs) or
twisting to the left (trunk), clavicle elevation, ankle dorsiflexion and inversion, wrist
flexion and radial deviation. 3-DoF joints apply flexion, then abduction/bend, then rotation.
Ranges of motion (``_dofs``) follow the AAOS normal values, widened a little for the trunk.

The rest pose stands upright with the arms hanging at the sides, palms facing the thighs.
Each foot carries two contact links, a heel and a forefoot sphere (the forefoot one centred
at the toe joint, as in the paper); their lowest points are the contact points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .arrays import FloatArray
from .body import DEFAULT_MASS, MASS_FRACTIONS, BodyDimensions
from .errors import ConfigError
from .geometry import matrix_to_quat
from .records import CONTACT_NAMES, N_Q, Clip, Skeleton

ROOT_DOF_NAMES: tuple[str, ...] = ("root_x", "root_y", "root_z", "root_yaw", "root_pitch", "root_roll")
_MAX_EFFORT = 2000.0  # N m; generous, the QP's torque cost is what keeps torques human
_MAX_VELOCITY = 30.0  # rad/s


@dataclass(frozen=True, slots=True)
class Dof:
    """One revolute degree of freedom: unit ``axis`` in the link frame, range in degrees."""

    name: str
    axis: tuple[float, float, float]
    lower_deg: float
    upper_deg: float


@dataclass(frozen=True, slots=True)
class Proxy:
    """A link's collision proxy: ``shape`` box (``size`` = extents), cylinder (radius,
    length, along ``axis``) or sphere (radius), centred at ``centre`` in the link frame."""

    shape: str
    size: tuple[float, ...]
    centre: tuple[float, float, float]
    axis: str = "z"

    def mesh(self) -> trimesh.Trimesh:
        if self.shape == "box":
            mesh = trimesh.creation.box(extents=self.size)
        elif self.shape == "cylinder":
            mesh = trimesh.creation.cylinder(radius=self.size[0], height=self.size[1], sections=32)
            if self.axis != "z":
                mesh.apply_transform(_AXIS_FROM_Z[self.axis])
        else:
            mesh = trimesh.creation.icosphere(subdivisions=3, radius=self.size[0])
        mesh.apply_translation(self.centre)
        return mesh


_AXIS_FROM_Z = {
    "x": trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)),
    "y": trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)),
}


@dataclass(frozen=True, slots=True)
class Link:
    """A rigid body: its joint point (``point``) sits at ``offset`` in the parent's frame.

    ``points``: further named points fixed to the link (end sites, contact sphere centres).
    """

    name: str
    parent: str | None
    point: str
    offset: tuple[float, float, float]
    dofs: tuple[Dof, ...]
    proxy: Proxy
    points: dict[str, tuple[float, float, float]] = field(default_factory=dict)


def _trunk_dofs(prefix: str, flexion: tuple[float, float], bend: float, twist: float) -> tuple[Dof, ...]:
    return (
        Dof(f"{prefix}_flexion", (0.0, 1.0, 0.0), *flexion),
        Dof(f"{prefix}_bend", (-1.0, 0.0, 0.0), -bend, bend),
        Dof(f"{prefix}_twist", (0.0, 0.0, 1.0), -twist, twist),
    )


def _links(d: BodyDimensions) -> tuple[Link, ...]:
    """The link table, parents first, for the given subject."""
    h = d.height
    r = d.contact_radius
    links = [
        Link(
            "pelvis",
            None,
            "pelvis",
            (0.0, 0.0, d.hip_height),
            (),
            Proxy(
                "box",
                (0.09 * h, d.hip_width + 0.07 * h, 1.5 * d.spine_lower),
                (0.0, 0.0, 0.25 * d.spine_lower),
            ),
        ),
        Link(
            "abdomen",
            "pelvis",
            "lumbar",
            (0.0, 0.0, d.spine_lower),
            _trunk_dofs("lumbar", (-30, 70), 30, 35),
            Proxy("box", (0.10 * h, 0.16 * h, d.spine_upper), (0.0, 0.0, d.spine_upper / 2)),
        ),
        Link(
            "thorax",
            "abdomen",
            "thoracic",
            (0.0, 0.0, d.spine_upper),
            _trunk_dofs("thoracic", (-25, 45), 25, 35),
            Proxy("box", (0.11 * h, 0.18 * h, d.chest), (0.0, 0.0, d.chest / 2)),
        ),
        Link(
            "head",
            "thorax",
            "neck",
            (0.0, 0.0, d.chest),
            _trunk_dofs("neck", (-60, 50), 45, 80),
            Proxy("sphere", (0.42 * d.head,), (0.0, 0.0, 0.58 * d.head)),
            {"head_top": (0.0, 0.0, d.head)},
        ),
    ]
    for side, lat in (("l", 1.0), ("r", -1.0)):
        links += [
            Link(
                f"{side}_clavicle",
                "thorax",
                f"{side}_clavicle",
                (0.0, lat * d.clavicle_spacing, d.clavicle_rise),
                (Dof(f"{side}_clavicle_elevation", (lat, 0.0, 0.0), -10, 30),),
                Proxy("cylinder", (0.012 * h, d.clavicle), (0.0, lat * d.clavicle / 2, 0.0), "y"),
            ),
            Link(
                f"{side}_upper_arm",
                f"{side}_clavicle",
                f"{side}_shoulder",
                (0.0, lat * d.clavicle, 0.0),
                (
                    Dof(f"{side}_shoulder_flexion", (0.0, -1.0, 0.0), -60, 180),
                    Dof(f"{side}_shoulder_abduction", (lat, 0.0, 0.0), -40, 180),
                    Dof(f"{side}_shoulder_rotation", (0.0, 0.0, -lat), -90, 90),
                ),
                Proxy("cylinder", (0.022 * h, d.upper_arm), (0.0, 0.0, -d.upper_arm / 2)),
            ),
            Link(
                f"{side}_forearm",
                f"{side}_upper_arm",
                f"{side}_elbow",
                (0.0, 0.0, -d.upper_arm),
                (Dof(f"{side}_elbow_flexion", (0.0, -1.0, 0.0), 0, 150),),
                Proxy("cylinder", (0.018 * h, d.forearm), (0.0, 0.0, -d.forearm / 2)),
            ),
            Link(
                f"{side}_hand",
                f"{side}_forearm",
                f"{side}_wrist",
                (0.0, 0.0, -d.forearm),
                (
                    Dof(f"{side}_wrist_flexion", (-lat, 0.0, 0.0), -70, 80),
                    Dof(f"{side}_wrist_deviation", (0.0, -1.0, 0.0), -30, 20),
                ),
                Proxy("box", (0.045 * h, 0.018 * h, d.hand), (0.0, 0.0, -d.hand / 2)),
                {f"{side}_hand_tip": (0.0, 0.0, -d.hand)},
            ),
        ]
    # Pinocchio needs depth-first order (each subtree contiguous): both arms, then both legs.
    for side, lat in (("l", 1.0), ("r", -1.0)):
        links += [
            Link(
                f"{side}_thigh",
                "pelvis",
                f"{side}_hip",
                (0.0, lat * d.hip_width / 2, 0.0),
                (
                    Dof(f"{side}_hip_flexion", (0.0, -1.0, 0.0), -20, 125),
                    Dof(f"{side}_hip_abduction", (lat, 0.0, 0.0), -30, 50),
                    Dof(f"{side}_hip_rotation", (0.0, 0.0, -lat), -45, 45),
                ),
                Proxy("cylinder", (0.036 * h, d.thigh), (0.0, 0.0, -d.thigh / 2)),
            ),
            Link(
                f"{side}_shank",
                f"{side}_thigh",
                f"{side}_knee",
                (0.0, 0.0, -d.thigh),
                (Dof(f"{side}_knee_flexion", (0.0, 1.0, 0.0), -5, 150),),
                Proxy("cylinder", (0.026 * h, d.shank), (0.0, 0.0, -d.shank / 2)),
            ),
            Link(
                f"{side}_foot",
                f"{side}_shank",
                f"{side}_ankle",
                (0.0, 0.0, -d.shank),
                (
                    Dof(f"{side}_ankle_dorsiflexion", (0.0, -1.0, 0.0), -50, 30),
                    Dof(f"{side}_ankle_inversion", (-lat, 0.0, 0.0), -20, 35),
                ),
                Proxy(
                    "box",
                    (d.heel_length + d.ball_length, 0.055 * h, d.ankle_height),
                    ((d.ball_length - d.heel_length) / 2, 0.0, -d.ankle_height / 2),
                ),
                {f"{side}_heel": (-d.heel_length + r, 0.0, -d.ankle_height + r)},
            ),
            Link(
                f"{side}_toes",
                f"{side}_foot",
                f"{side}_toe",
                (d.ball_length, 0.0, -d.ankle_height + r),
                (Dof(f"{side}_toe_flexion", (0.0, 1.0, 0.0), -60, 40),),
                Proxy("box", (d.toe_length, 0.055 * h, 2 * r), (d.toe_length / 2, 0.0, 0.0)),
                {f"{side}_forefoot": (0.0, 0.0, 0.0), f"{side}_toe_tip": (d.toe_length, 0.0, 0.0)},
            ),
        ]
    return tuple(links)


def _revolute(axis: tuple[float, float, float]) -> pin.JointModel:
    """The cheapest Pinocchio joint model for a unit axis."""
    for i, aligned in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        if axis[i] == 1.0:
            return aligned()
    return pin.JointModelRevoluteUnaligned(*axis)


class Character:
    """A floating-base, torque-controlled humanoid built as a Pinocchio model.

    The instance owns one ``pinocchio.Data``: its methods are not thread-safe; give each
    thread its own ``Character``. Methods taking ``q`` run the needed kinematics themselves.
    """

    def __init__(self, dims: BodyDimensions | None = None, mass: float = DEFAULT_MASS) -> None:
        if not (np.isfinite(mass) and 10.0 <= mass <= 300.0):
            raise ConfigError(f"body mass must be between 10 and 300 kg, got {mass}")
        self.dims = dims if dims is not None else BodyDimensions.from_height()
        self.mass = float(mass)
        self.links = _links(self.dims)
        self.model = self._build_model()
        self.data = self.model.createData()
        self.dof_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.q_lower = self.model.lowerPositionLimit.copy()
        self.q_upper = self.model.upperPositionLimit.copy()
        self.point_names: tuple[str, ...] = tuple(
            name for link in self.links for name in (link.point, *link.points)
        )
        self._point_ids = [self.model.getFrameId(n, pin.FrameType.OP_FRAME) for n in self.point_names]
        self._contact_ids = [self.model.getFrameId(n, pin.FrameType.OP_FRAME) for n in CONTACT_NAMES]
        self.contact_radius = self.dims.contact_radius
        self._joint_axes = np.array([dof.axis for link in self.links for dof in link.dofs])  # (37, 3)
        self._link_dof_columns = [
            [self.dof_index(dof.name) - 6 for dof in link.dofs] for link in self.links[1:]
        ]

    @classmethod
    def from_height(cls, height: float, mass: float = DEFAULT_MASS) -> Character:
        return cls(BodyDimensions.from_height(height), mass)

    # -- construction -------------------------------------------------------------------

    def _build_model(self) -> pin.Model:
        model = pin.Model()
        model.name = "physcap_humanoid"
        parent = 0
        root_models = (
            pin.JointModelPX(),
            pin.JointModelPY(),
            pin.JointModelPZ(),
            pin.JointModelRZ(),
            pin.JointModelRY(),
            pin.JointModelRX(),
        )
        for name, joint_model in zip(ROOT_DOF_NAMES, root_models):
            parent = model.addJoint(
                parent,
                joint_model,
                pin.SE3.Identity(),
                name,
                np.zeros(1),
                np.full(1, 1e3),
                np.full(1, -1e6),
                np.full(1, 1e6),
            )
            model.addJointFrame(parent)
        last_joint = {"pelvis": parent}
        for link in self.links:
            if link.dofs:
                placement = pin.SE3(np.eye(3), np.array(link.offset))
                parent = last_joint[link.parent]
                for dof in link.dofs:
                    parent = model.addJoint(
                        parent,
                        _revolute(dof.axis),
                        placement,
                        dof.name,
                        np.full(1, _MAX_EFFORT),
                        np.full(1, _MAX_VELOCITY),
                        np.full(1, np.radians(dof.lower_deg)),
                        np.full(1, np.radians(dof.upper_deg)),
                    )
                    model.addJointFrame(parent)
                    placement = pin.SE3.Identity()
                last_joint[link.name] = parent
            joint = last_joint[link.name]
            mesh = link.proxy.mesh()
            link_mass = MASS_FRACTIONS[link.name] * self.mass
            mesh.density = link_mass / mesh.volume
            model.appendBodyToJoint(
                joint, pin.Inertia(link_mass, mesh.center_mass, mesh.moment_inertia), pin.SE3.Identity()
            )
            body_frame = model.addBodyFrame(
                link.name, joint, pin.SE3.Identity(), model.getFrameId(model.names[joint])
            )
            for name, offset in ((link.point, (0.0, 0.0, 0.0)), *link.points.items()):
                model.addFrame(
                    pin.Frame(
                        name, joint, body_frame, pin.SE3(np.eye(3), np.array(offset)), pin.FrameType.OP_FRAME
                    )
                )
        if model.nq != N_Q:
            raise AssertionError(f"character has {model.nq} coordinates, expected {N_Q}")
        return model

    # -- configuration helpers ------------------------------------------------------------

    def neutral_q(self) -> FloatArray:
        """The rest pose standing on the floor, facing +x."""
        q = np.zeros(N_Q)
        q[2] = self.dims.hip_height
        return q

    def dof_index(self, name: str) -> int:
        try:
            return self.dof_names.index(name)
        except ValueError:
            raise ConfigError(f"the character has no degree of freedom {name!r}") from None

    def point_frame_ids(self, names: tuple[str, ...] | list[str]) -> list[int]:
        """Pinocchio frame indices of named points (for solvers that call Pinocchio directly)."""
        unknown = [n for n in names if n not in self.point_names]
        if unknown:
            raise ConfigError(f"the character has no points {', '.join(unknown)}")
        return [self._point_ids[self.point_names.index(n)] for n in names]

    def clamp(self, q: FloatArray) -> FloatArray:
        """``q`` with every joint angle inside its range of motion."""
        return np.clip(q, self.q_lower, self.q_upper)

    # -- kinematics and dynamics ------------------------------------------------------------

    def point_positions(self, q: FloatArray) -> FloatArray:
        """World positions (P, 3) of ``point_names`` (joint centres, end sites, contact centres)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[i].translation for i in self._point_ids])

    def contact_points(self, q: FloatArray) -> FloatArray:
        """World positions (4, 3) of the lowest points of the contact spheres, ``CONTACT_NAMES``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        centres = np.array([self.data.oMf[i].translation for i in self._contact_ids])
        centres[:, 2] -= self.contact_radius
        return centres

    def frame_jacobian(self, q: FloatArray, point: str) -> FloatArray:
        """(6, 43) Jacobian of a named point: linear then angular velocity, world-aligned axes."""
        if point not in self.point_names:
            raise ConfigError(f"the character has no point {point!r}")
        frame_id = self._point_ids[self.point_names.index(point)]
        return pin.computeFrameJacobian(self.model, self.data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)

    def contact_jacobians(self, q: FloatArray) -> FloatArray:
        """(4, 3, 43) linear Jacobians of the contact points (the sphere centres' Jacobians:
        the lowest point is a constant world offset from the centre)."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return np.array(
            [
                pin.getFrameJacobian(self.model, self.data, i, pin.LOCAL_WORLD_ALIGNED)[:3]
                for i in self._contact_ids
            ]
        )

    def center_of_mass(self, q: FloatArray) -> FloatArray:
        """World position (3,) of the centre of mass."""
        return pin.centerOfMass(self.model, self.data, q).copy()

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """Joint-space inertia matrix M(q), (43, 43), symmetric."""
        upper = pin.crba(self.model, self.data, q)
        return np.triu(upper) + np.triu(upper, 1).T

    def nonlinear_effects(self, q: FloatArray, qdot: FloatArray) -> FloatArray:
        """c(q, qdot) (43,): Coriolis, centrifugal and gravity terms, so M qddot + c = tau."""
        return pin.nonLinearEffects(self.model, self.data, q, qdot).copy()

    # -- records and files ----------------------------------------------------------------

    @cached_property
    def skeleton(self) -> Skeleton:
        """The exported hierarchy: one joint per link, at the link's joint point."""
        names = tuple(link.name for link in self.links)
        return Skeleton(
            names=names,
            parents=tuple(-1 if link.parent is None else names.index(link.parent) for link in self.links),
            offsets=np.array([link.offset for link in self.links]),
        )

    def local_rotations(self, qs: FloatArray) -> FloatArray:
        """Per-link rotations relative to the parent, (F, L, 3, 3), from configurations (F, 43)."""
        qs = np.atleast_2d(qs)
        n = qs.shape[0]
        rotations = np.zeros((n, len(self.links), 3, 3))
        rotations[:, 0] = Rotation.from_euler("ZYX", qs[:, 3:6]).as_matrix()
        # One batched conversion for all 37 revolute DoFs, then each link's product in order.
        dof_R = Rotation.from_rotvec((qs[:, 6:, None] * self._joint_axes).reshape(-1, 3)).as_matrix()
        dof_R = dof_R.reshape(n, -1, 3, 3)
        for i, columns in enumerate(self._link_dof_columns, start=1):
            R = dof_R[:, columns[0]]
            for column in columns[1:]:
                R = R @ dof_R[:, column]
            rotations[:, i] = R
        return rotations

    def clip(self, times: FloatArray, qs: FloatArray, contacts: NDArray[np.bool_] | None = None) -> Clip:
        """A Clip of this character's skeleton from configurations (F, 43) at ``times`` (F,)."""
        qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        return Clip(self.skeleton, times, qs[:, :3], matrix_to_quat(self.local_rotations(qs)), contacts)

    @cached_property
    def bones(self) -> tuple[tuple[str, str], ...]:
        """Pairs of point names joined by a bone, for drawing: parent joint to child joint,
        and each link's joint to its end sites and contact centres."""
        point_of = {link.name: link.point for link in self.links}
        pairs = [(point_of[link.parent], link.point) for link in self.links if link.parent is not None]
        pairs += [
            (link.point, extra) for link in self.links for extra, offset in link.points.items() if any(offset)
        ]
        return tuple(pairs)

    def proxies(self) -> dict[str, trimesh.Trimesh]:
        """Collision-proxy meshes keyed by link name, each in its link's frame."""
        return {link.name: link.proxy.mesh() for link in self.links}

    def to_urdf(self) -> str:
        """The model as URDF text (for inspection; the model itself is built in code)."""
        robot = ElementTree.Element("robot", name=self.model.name)
        ElementTree.SubElement(robot, "link", name="world")
        inertias = {
            link.name: self.model.inertias[
                self.model.frames[self.model.getFrameId(link.name, pin.FrameType.BODY)].parentJoint
            ]
            for link in self.links
        }

        def add_link(name: str, link: Link | None) -> None:
            element = ElementTree.SubElement(robot, "link", name=name)
            if link is None:
                return
            inertia = inertias[link.name]
            inertial = ElementTree.SubElement(element, "inertial")
            ElementTree.SubElement(inertial, "origin", xyz=_xyz(inertia.lever), rpy="0 0 0")
            ElementTree.SubElement(inertial, "mass", value=f"{inertia.mass:.9g}")
            tensor = inertia.inertia
            ElementTree.SubElement(
                inertial,
                "inertia",
                ixx=f"{tensor[0, 0]:.9g}",
                ixy=f"{tensor[0, 1]:.9g}",
                ixz=f"{tensor[0, 2]:.9g}",
                iyy=f"{tensor[1, 1]:.9g}",
                iyz=f"{tensor[1, 2]:.9g}",
                izz=f"{tensor[2, 2]:.9g}",
            )
            proxy = link.proxy
            rpy = {"z": "0 0 0", "x": f"0 {np.pi / 2:.9g} 0", "y": f"{-np.pi / 2:.9g} 0 0"}[proxy.axis]
            for tag in ("visual", "collision"):
                part = ElementTree.SubElement(element, tag)
                ElementTree.SubElement(part, "origin", xyz=_xyz(proxy.centre), rpy=rpy)
                geometry = ElementTree.SubElement(part, "geometry")
                if proxy.shape == "box":
                    ElementTree.SubElement(geometry, "box", size=_xyz(proxy.size))
                elif proxy.shape == "cylinder":
                    ElementTree.SubElement(
                        geometry, "cylinder", radius=f"{proxy.size[0]:.9g}", length=f"{proxy.size[1]:.9g}"
                    )
                else:
                    ElementTree.SubElement(geometry, "sphere", radius=f"{proxy.size[0]:.9g}")

        def add_joint(
            name: str,
            kind: str,
            parent: str,
            child: str,
            offset: tuple[float, ...],
            axis: tuple[float, ...],
            limits: tuple[float, float, float, float],
        ) -> None:
            joint = ElementTree.SubElement(robot, "joint", name=name, type=kind)
            ElementTree.SubElement(joint, "parent", link=parent)
            ElementTree.SubElement(joint, "child", link=child)
            ElementTree.SubElement(joint, "origin", xyz=_xyz(offset), rpy="0 0 0")
            ElementTree.SubElement(joint, "axis", xyz=_xyz(axis))
            lower, upper, effort, velocity = limits
            ElementTree.SubElement(
                joint,
                "limit",
                lower=f"{lower:.9g}",
                upper=f"{upper:.9g}",
                effort=f"{effort:.9g}",
                velocity=f"{velocity:.9g}",
            )

        parent = "world"
        root_axes = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0))
        for i, (name, axis) in enumerate(zip(ROOT_DOF_NAMES, root_axes)):
            child = "pelvis" if i == 5 else f"{name}_link"
            add_link(child, self.links[0] if i == 5 else None)
            add_joint(
                name,
                "prismatic" if i < 3 else "revolute",
                parent,
                child,
                (0, 0, 0),
                axis,
                (-1e6, 1e6, 0.0, 1e3),
            )
            parent = child
        for link in self.links[1:]:
            parent, offset = link.parent, link.offset
            for k, dof in enumerate(link.dofs):
                last = k == len(link.dofs) - 1
                child = link.name if last else f"{link.name}__{dof.name}"
                add_link(child, link if last else None)
                add_joint(
                    dof.name,
                    "revolute",
                    parent,
                    child,
                    offset,
                    dof.axis,
                    (np.radians(dof.lower_deg), np.radians(dof.upper_deg), _MAX_EFFORT, _MAX_VELOCITY),
                )
                parent, offset = child, (0.0, 0.0, 0.0)
        ElementTree.indent(robot)
        return ElementTree.tostring(robot, encoding="unicode", xml_declaration=True) + "\n"

    def summary(self) -> str:
        """A human-readable description of the character."""
        q = self.neutral_q()
        com = self.center_of_mass(q)
        lines = [
            f"physcap character: height {self.dims.height:.3f} m, mass {self.mass:.1f} kg",
            f"  coordinates: {self.model.nq} (root 6 + {self.model.nq - 6} revolute joints), "
            f"{len(self.links)} links, {len(CONTACT_NAMES)} contact links",
            f"  standing centre of mass: {com[2]:.3f} m ({100 * com[2] / self.dims.height:.1f} % of height)",
            "  link             mass kg  joint DoFs (range deg)",
        ]
        for link in self.links:
            inertia = self.model.inertias[
                self.model.frames[self.model.getFrameId(link.name, pin.FrameType.BODY)].parentJoint
            ]
            dofs = ", ".join(f"{d.name} [{d.lower_deg:g}, {d.upper_deg:g}]" for d in link.dofs) or "root (6)"
            lines.append(f"  {link.name:<15} {inertia.mass:8.2f}  {dofs}")
        return "\n".join(lines)


def _xyz(values: object) -> str:
    return " ".join(f"{v:.9g}" for v in np.asarray(values, dtype=np.float64))
