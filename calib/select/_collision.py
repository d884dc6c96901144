"""Self-collision of candidate configurations, from the URDF's collision geometry (trimesh).

Each link's <collision> elements (cylinder, box, sphere, or a mesh file read with trimesh) are bounded
by capsules: a cylinder by the capsule of the same axis and radius, a box by the capsule along its
longest side through the centre of the other two, a sphere exactly, a mesh by the capsule of its
smallest bounding cylinder (trimesh). The capsule test is vectorised over all configurations and
conservative. Where it flags a pair, and manifold3d is available (trimesh's boolean engine), the real
shapes are intersected as meshes and only a positive volume counts: the test is then exact for the
URDF's primitives. Pairs that can never be told apart from touching are not checked: links joined by a
joint, and pairs that touch in nearly every configuration of a well-spread reference set (geometry
that overlaps by construction, as at a joint). Both are reported.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calib import se3
from calib.select._measures import SelectionError

Array = npt.NDArray[np.float64]
#: Pairs touching in at least this share of the reference configurations are taken as touching by design.
ALWAYS_TOUCHING = 0.95


@dataclass(frozen=True)
class Shape:
    """One collision shape of a link, with its bounding capsule.

    Attributes:
        link: the URDF link it belongs to.
        p0, p1: (3,) the capsule's segment ends in the link frame, m.
        radius: the capsule radius, m.
        mesh: the shape as a trimesh.Trimesh in the link frame (for the exact test), or None.
    """

    link: str
    p0: Array
    p1: Array
    radius: float
    mesh: Any = None


def _segment_distance(a0: Array, a1: Array, b0: Array, b1: Array) -> Array:
    """(N,) distances between segments [a0, a1] and [b0, b1], each (N, 3) (Ericson, Real-Time Collision
    Detection, section 5.1.9, vectorised; degenerate segments are points)."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("ni,ni->n", d1, d1)
    e = np.einsum("ni,ni->n", d2, d2)
    f = np.einsum("ni,ni->n", d2, r)
    c = np.einsum("ni,ni->n", d1, r)
    b = np.einsum("ni,ni->n", d1, d2)
    eps = 1e-15
    denom = a * e - b * b
    safe_a = np.where(a > eps, a, 1.0)
    safe_e = np.where(e > eps, e, 1.0)
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0, np.clip(-c / safe_a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    s = np.where(a > eps, s, 0.0)
    t = np.where(e > eps, np.where(a > eps, t, np.clip(f / safe_e, 0.0, 1.0)), 0.0)
    return np.linalg.norm(a0 + d1 * s[:, None] - (b0 + d2 * t[:, None]), axis=1)


def _capsule_of(kind: str, dims: Sequence[float], T_link_shape: Array) -> tuple[Array, Array, float]:
    if kind == "cylinder":
        radius, length = dims
        ends = np.array([[0, 0, -length / 2, 1], [0, 0, length / 2, 1]])
    elif kind == "sphere":
        radius = dims[0]
        ends = np.array([[0, 0, 0, 1.0], [0, 0, 0, 1.0]])
    else:  # box
        size = np.asarray(dims, dtype=np.float64)
        k = int(np.argmax(size))
        others = np.delete(size, k)
        radius = float(np.hypot(*(others / 2)))
        ends = np.zeros((2, 4))
        ends[:, 3] = 1.0
        ends[0, k], ends[1, k] = -size[k] / 2, size[k] / 2
    p = (T_link_shape @ ends.T).T[:, :3]
    return p[0], p[1], float(radius)


def _shapes_of_link(link: Any, mesh_dir: Path | None, notes: list[str]) -> list[Shape]:
    import trimesh

    out = []
    for col in link.collisions:
        T = np.eye(4) if col.origin is None else np.asarray(col.origin, dtype=np.float64)
        geo = col.geometry
        if geo.cylinder is not None:
            dims, kind = (float(geo.cylinder.radius), float(geo.cylinder.length)), "cylinder"
            mesh = trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=24, transform=T)
        elif geo.sphere is not None:
            dims, kind = (float(geo.sphere.radius),), "sphere"
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=dims[0])
            mesh.apply_transform(T)
        elif geo.box is not None:
            dims, kind = tuple(float(v) for v in geo.box.size), "box"
            mesh = trimesh.creation.box(extents=dims, transform=T)
        elif geo.mesh is not None:
            path = Path(str(geo.mesh.filename).removeprefix("file://"))
            if not path.is_absolute() and mesh_dir is not None:
                path = mesh_dir / path
            if not path.is_file():
                notes.append(f"link {link.name}: collision mesh {geo.mesh.filename} not found, not checked")
                continue
            loaded: Any = trimesh.load(path, force="mesh")
            if geo.mesh.scale is not None:
                loaded.apply_scale(np.asarray(geo.mesh.scale, dtype=np.float64))
            loaded.apply_transform(T)
            cyl = loaded.bounding_cylinder
            axis_T = np.asarray(cyl.primitive.transform, dtype=np.float64)
            dims, kind = (float(cyl.primitive.radius), float(cyl.primitive.height)), "cylinder"
            p0, p1, r = _capsule_of(kind, dims, axis_T)
            out.append(Shape(link.name, p0, p1, r, loaded))
            continue
        else:
            continue
        p0, p1, r = _capsule_of(kind, dims, T)
        out.append(Shape(link.name, p0, p1, r, mesh))
    return out


@dataclass(frozen=True, eq=False)
class SelfCollision:
    """The self-collision check of a URDF robot.

    Attributes:
        joint_names: the actuated joints the configurations give, in order.
        shapes: every collision shape.
        pairs: the link pairs that are checked.
        skipped: link pairs not checked, each with the reason.
        padding_m: a clearance added to every capsule radius.
        notes: what could not be loaded.
    """

    joint_names: tuple[str, ...]
    shapes: tuple[Shape, ...]
    pairs: tuple[tuple[str, str], ...]
    skipped: dict[str, str] = field(default_factory=dict)
    padding_m: float = 0.0
    notes: tuple[str, ...] = ()
    _urdf: Any = None

    @classmethod
    def from_urdf(cls, urdf: Any, joint_names: Sequence[str], *, mesh_dir: str | Path | None = None,
                  padding_m: float = 0.0, ignore_pairs: Sequence[Sequence[str]] = (),
                  reference_qs: npt.ArrayLike | None = None) -> SelfCollision | None:
        """The check for a yourdfpy URDF, or None when it has no collision geometry.

        Args:
            urdf: a yourdfpy.URDF.
            joint_names: the configurations' joints (others are held at 0).
            mesh_dir: where relative mesh file names are found (the cell directory).
            padding_m: clearance added to every capsule.
            ignore_pairs: link pairs not to check (the planning config's "ignore_pairs").
            reference_qs: (k, n) well-spread configurations to find pairs that always touch.
        """
        notes: list[str] = []
        shapes = [s for link in urdf.robot.links
                  for s in _shapes_of_link(link, None if mesh_dir is None else Path(mesh_dir), notes)]
        if not shapes:
            return None
        links = sorted({s.link for s in shapes})
        adjacent = {frozenset((j.parent, j.child)) for j in urdf.robot.joints}
        skipped: dict[str, str] = {}
        pairs = []
        ignored = {frozenset(p) for p in ignore_pairs}
        for a, b in itertools.combinations(links, 2):
            key = frozenset((a, b))
            if key in adjacent:
                skipped[f"{a}-{b}"] = "joined by a joint"
            elif key in ignored:
                skipped[f"{a}-{b}"] = "ignored by the planning configuration"
            else:
                pairs.append((a, b))
        check = cls(tuple(joint_names), tuple(shapes), tuple(pairs), skipped, float(padding_m), tuple(notes), urdf)
        if reference_qs is not None and pairs:
            touching = check.pair_contacts(np.asarray(reference_qs, dtype=np.float64), exact=False)
            keep = []
            for pair, share in zip(pairs, touching.mean(axis=0), strict=True):
                if share >= ALWAYS_TOUCHING:
                    skipped[f"{pair[0]}-{pair[1]}"] = f"touching in {share:.0%} of reference configurations (by design)"
                else:
                    keep.append(pair)
            check = cls(tuple(joint_names), tuple(shapes), tuple(keep), skipped, float(padding_m), tuple(notes), urdf)
        return check

    def link_poses(self, qs: npt.ArrayLike) -> dict[str, Array]:
        """Each link's pose in the URDF root frame, (N, 4, 4), for configurations qs (N, n)."""
        q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        n = q.shape[0]
        value = dict(zip(self.joint_names, q.T, strict=True))
        robot = self._urdf.robot
        by_child = {j.child: j for j in robot.joints}
        poses: dict[str, Array] = {}

        def pose(link: str) -> Array:
            if link in poses:
                return poses[link]
            joint = by_child.get(link)
            if joint is None:
                poses[link] = np.broadcast_to(np.eye(4), (n, 4, 4))
                return poses[link]
            parent = pose(joint.parent)
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=np.float64)
            qj = value.get(joint.name, np.zeros(n))
            if joint.mimic is not None:
                qj = value.get(joint.mimic.joint, np.zeros(n)) * (joint.mimic.multiplier or 1.0) \
                    + (joint.mimic.offset or 0.0)
            axis = np.asarray(joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64)
            if joint.type in ("revolute", "continuous"):
                motion = se3.axis_angle_rotation(axis / np.linalg.norm(axis), qj)
            elif joint.type == "prismatic":
                motion = se3.translation(qj[:, None] * (axis / np.linalg.norm(axis)))
            else:
                motion = np.broadcast_to(np.eye(4), (n, 4, 4))
            poses[link] = parent @ origin @ motion
            return poses[link]

        return {s.link: pose(s.link) for s in self.shapes}

    def pair_contacts(self, qs: npt.ArrayLike, *, exact: bool = True) -> npt.NDArray[np.bool_]:
        """(N, n_pairs) True where a checked pair collides (capsules; refined as meshes when `exact`)."""
        q = np.atleast_2d(np.asarray(qs, dtype=np.float64))
        poses = self.link_poses(q)
        by_link: dict[str, list[Shape]] = {}
        for s in self.shapes:
            by_link.setdefault(s.link, []).append(s)
        out = np.zeros((q.shape[0], len(self.pairs)), dtype=bool)
        for k, (a, b) in enumerate(self.pairs):
            for sa in by_link[a]:
                for sb in by_link[b]:
                    ends = []
                    for s, link in ((sa, a), (sb, b)):
                        T = poses[link]
                        ends += [T[:, :3, :3] @ s.p0 + T[:, :3, 3], T[:, :3, :3] @ s.p1 + T[:, :3, 3]]
                    dist = _segment_distance(*ends)
                    hit = dist < sa.radius + sb.radius + 2 * self.padding_m
                    if exact and self.padding_m == 0.0 and hit.any():
                        hit &= self._mesh_hits(sa, sb, poses[a], poses[b], hit)
                    out[:, k] |= hit
        return out

    def _mesh_hits(self, sa: Shape, sb: Shape, Ta: Array, Tb: Array, rows: npt.NDArray[np.bool_]) -> npt.NDArray[
            np.bool_]:
        """Refine capsule hits by mesh intersection volume (needs manifold3d; else keep the capsule hits)."""
        if sa.mesh is None or sb.mesh is None or not exact_available():
            return rows
        import trimesh

        out = rows.copy()
        for i in np.flatnonzero(rows):
            ma = sa.mesh.copy()
            ma.apply_transform(Ta[i])
            mb = sb.mesh.copy()
            mb.apply_transform(Tb[i])
            inter = trimesh.boolean.intersection([ma, mb], engine="manifold")
            out[i] = inter is not None and not inter.is_empty and float(inter.volume) > 1e-12
        return out

    def colliding(self, qs: npt.ArrayLike) -> tuple[npt.NDArray[np.bool_], dict[str, int]]:
        """(N,) True for configurations in self-collision, and how many collide per link pair."""
        contacts = self.pair_contacts(qs)
        per_pair = {f"{a}-{b}": int(n) for (a, b), n in zip(self.pairs, contacts.sum(axis=0), strict=True) if n}
        return np.any(contacts, axis=1), per_pair

    @property
    def method(self) -> str:
        if self.padding_m > 0 or not exact_available():
            return "capsule bounds of the collision geometry (conservative)"
        return "capsule bounds, refined by mesh intersection (trimesh with manifold3d)"


def exact_available() -> bool:
    """True when trimesh can intersect meshes (its manifold3d engine is installed)."""
    try:
        import manifold3d  # noqa: F401
    except ImportError:
        return False
    return True


def load_collision_urdf(text: str, label: str = "robot.urdf") -> Any:
    """A yourdfpy URDF with its collision elements (geometry read lazily by `SelfCollision`)."""
    from calib.io import load_urdf_checked

    return load_urdf_checked(text, label)


def check_pairs(value: Any, what: str) -> list[tuple[str, str]]:
    """A list of [link, link] pairs from a JSON value, or a SelectionError."""
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(p, list) and len(p) == 2 for p in value):
        raise SelectionError(f"{what}: expected a list of [link, link] pairs")
    return [(str(a), str(b)) for a, b in value]
