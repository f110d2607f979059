"""Obstacle primitives: cuboids and cylinders, and `Obstacles`, the dataset contract's arrays.

Frames: every primitive is given in the robot base frame (panda_link0). A primitive's pose is its
centre plus a quaternion (w, x, y, z); a cylinder's axis is its local z axis. Sizes are full side
lengths (cuboid `dims`) and full `height` (cylinder), in metres.

Signed distances are exact (negative inside). `scenes/` re-exports these classes; this module must
never import `scenes`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from robot.transforms import make_pose, quat_to_matrix

__all__ = ["Cuboid", "Cylinder", "Obstacles", "cuboid_sdf", "cylinder_sdf", "ARRAY_NAMES"]

#: Names of the contract's per-scene obstacle arrays, in the order of :meth:`Obstacles.arrays`.
ARRAY_NAMES = (
    "cuboid_centers",
    "cuboid_dims",
    "cuboid_quats",
    "cylinder_centers",
    "cylinder_radii",
    "cylinder_heights",
    "cylinder_quats",
)


def _vector(value, n: int, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} elements, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf: {arr.tolist()}")
    arr.flags.writeable = False
    return arr


def _quat(value, name: str = "quat") -> np.ndarray:
    q = np.array(value, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be 4 finite numbers (w, x, y, z), got {np.asarray(value).tolist()}")
    norm = np.linalg.norm(q)
    if norm < 1e-9:
        raise ValueError(f"{name} must be a non-zero quaternion (w, x, y, z), got {q.tolist()}")
    q = q / norm
    q.flags.writeable = False
    return q


def _nonneg(value, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


def cuboid_sdf(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact signed distance of points in a cuboid's frame; local (..., 3), half extents (..., 3)."""
    d = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(np.max(d, axis=-1), 0.0)
    return outside + inside


def cylinder_sdf(local: np.ndarray, radius: np.ndarray, half_height: np.ndarray) -> np.ndarray:
    """Exact signed distance of points in a cylinder's frame (axis z); local (..., 3)."""
    dr = np.hypot(local[..., 0], local[..., 1]) - radius
    dz = np.abs(local[..., 2]) - half_height
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    inside = np.minimum(np.maximum(dr, dz), 0.0)
    return outside + inside


@dataclass(frozen=True, eq=False)
class Cuboid:
    """A box. center (3,) [m], dims (3,) full side lengths [m], quat (4,) (w, x, y, z), base frame."""

    center: np.ndarray
    dims: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self):
        object.__setattr__(self, "center", _vector(self.center, 3, "center"))
        dims = _vector(self.dims, 3, "dims")
        if np.any(dims < 0):
            raise ValueError(f"dims must be >= 0 (full side lengths in metres), got {dims.tolist()}")
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "quat", _quat(self.quat))

    def __eq__(self, other) -> bool:
        return isinstance(other, Cuboid) and all(
            np.array_equal(getattr(self, f), getattr(other, f)) for f in ("center", "dims", "quat")
        )

    __hash__ = object.__hash__

    def __repr__(self) -> str:
        return f"Cuboid(center={self.center.tolist()}, dims={self.dims.tolist()}, quat={self.quat.tolist()})"

    @property
    def rotation(self) -> np.ndarray:
        """R_cuboid_in_base (3, 3)."""
        return quat_to_matrix(self.quat)

    @property
    def pose(self) -> np.ndarray:
        """T_cuboid_in_base (4, 4)."""
        return make_pose(self.rotation, self.center)

    @property
    def surface_area(self) -> float:
        a, b, c = self.dims
        return float(2 * (a * b + b * c + a * c))

    @property
    def is_empty(self) -> bool:
        return bool(np.any(self.dims <= 0))

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) in the base frame -> (N,); negative inside."""
        p = _as_points(points)
        local = (p - self.center) @ self.rotation
        return cuboid_sdf(local, self.dims / 2)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points uniform by area on the surface, base frame, (n, 3)."""
        a, b, c = self.dims / 2
        # faces: (normal axis, sign); area of a face normal to axis k is the product of the other two
        face_areas = np.array([b * c, b * c, a * c, a * c, a * b, a * b])
        total = face_areas.sum()
        if total <= 0:
            return np.repeat(self.center[None], n, axis=0)
        face = rng.choice(6, size=n, p=face_areas / total)
        local = (rng.random((n, 3)) * 2 - 1) * self.dims / 2
        axis = face // 2
        sign = np.where(face % 2 == 0, 1.0, -1.0)
        local[np.arange(n), axis] = sign * (self.dims / 2)[axis]
        return local @ self.rotation.T + self.center

    def mesh(self):
        """trimesh.Trimesh of the box in the base frame."""
        import trimesh

        return trimesh.creation.box(extents=self.dims, transform=self.pose)


@dataclass(frozen=True, eq=False)
class Cylinder:
    """A solid cylinder; center (3,) [m], radius [m], height (full) [m], quat (w, x, y, z); axis local z."""

    center: np.ndarray
    radius: float
    height: float
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self):
        object.__setattr__(self, "center", _vector(self.center, 3, "center"))
        object.__setattr__(self, "radius", _nonneg(self.radius, "radius"))
        object.__setattr__(self, "height", _nonneg(self.height, "height"))
        object.__setattr__(self, "quat", _quat(self.quat))

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Cylinder)
            and np.array_equal(self.center, other.center)
            and self.radius == other.radius
            and self.height == other.height
            and np.array_equal(self.quat, other.quat)
        )

    __hash__ = object.__hash__

    def __repr__(self) -> str:
        return (
            f"Cylinder(center={self.center.tolist()}, radius={self.radius}, height={self.height}, "
            f"quat={self.quat.tolist()})"
        )

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quat)

    @property
    def pose(self) -> np.ndarray:
        return make_pose(self.rotation, self.center)

    @property
    def surface_area(self) -> float:
        return float(2 * np.pi * self.radius * (self.radius + self.height))

    @property
    def is_empty(self) -> bool:
        return self.radius <= 0 or self.height <= 0

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) in the base frame -> (N,); negative inside."""
        p = _as_points(points)
        local = (p - self.center) @ self.rotation
        return cylinder_sdf(local, self.radius, self.height / 2)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points uniform by area on the surface (side and both caps), base frame, (n, 3)."""
        r, h = self.radius, self.height
        side, cap = 2 * np.pi * r * h, np.pi * r * r
        total = side + 2 * cap
        if total <= 0:
            return np.repeat(self.center[None], n, axis=0)
        part = rng.choice(3, size=n, p=np.array([side, cap, cap]) / total)
        theta = rng.random(n) * 2 * np.pi
        rho = np.where(part == 0, r, r * np.sqrt(rng.random(n)))
        z = np.where(part == 0, (rng.random(n) - 0.5) * h, np.where(part == 1, h / 2, -h / 2))
        local = np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=-1)
        return local @ self.rotation.T + self.center

    def mesh(self, sections: int = 48):
        """trimesh.Trimesh of the cylinder (a `sections`-gon prism) in the base frame."""
        import trimesh

        return trimesh.creation.cylinder(radius=self.radius, height=self.height, sections=sections, transform=self.pose)


def _array(value, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape((0,) + shape_tail)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (N, {', '.join(map(str, shape_tail))}), got {arr.shape}".replace(", )", ")"))
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Obstacles:
    """A scene's obstacles as the dataset contract's arrays (base frame, metres, quats w x y z).

    Attributes:
        cuboid_centers: (C, 3); cuboid_dims: (C, 3) full side lengths; cuboid_quats: (C, 4).
        cylinder_centers: (Y, 3); cylinder_radii: (Y,); cylinder_heights: (Y,) full heights;
        cylinder_quats: (Y, 4). Cylinder axis = local z.

    Rows are real primitives (no padding); :meth:`padded` makes the padded storage form and
    :meth:`from_arrays` reads it back, dropping the zero-size rows.
    """

    cuboid_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cuboid_dims: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cuboid_quats: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    cylinder_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cylinder_radii: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    cylinder_heights: np.ndarray = field(default_factory=lambda: np.zeros((0,)))
    cylinder_quats: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def __post_init__(self):
        tails = {
            "cuboid_centers": (3,),
            "cuboid_dims": (3,),
            "cuboid_quats": (4,),
            "cylinder_centers": (3,),
            "cylinder_radii": (),
            "cylinder_heights": (),
            "cylinder_quats": (4,),
        }
        for name, tail in tails.items():
            object.__setattr__(self, name, _array(getattr(self, name), tail, name))
        c, y = len(self.cuboid_centers), len(self.cylinder_centers)
        for name in ("cuboid_dims", "cuboid_quats"):
            if len(getattr(self, name)) != c:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, cuboid_centers has {c}")
        for name in ("cylinder_radii", "cylinder_heights", "cylinder_quats"):
            if len(getattr(self, name)) != y:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, cylinder_centers has {y}")
        for name in ("cuboid_dims", "cylinder_radii", "cylinder_heights"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"{name} must be >= 0, got a minimum of {getattr(self, name).min()}")
        for name in ("cuboid_quats", "cylinder_quats"):
            q = getattr(self, name)
            norm = np.linalg.norm(q, axis=-1)
            if np.any(norm < 1e-9):
                raise ValueError(f"{name} holds a zero quaternion (row {int(np.argmin(norm))})")
            q = q / norm[:, None]
            q.flags.writeable = False
            object.__setattr__(self, name, q)

    # ---- construction -------------------------------------------------------------------------
    @classmethod
    def from_primitives(cls, primitives: Sequence[Cuboid | Cylinder]) -> "Obstacles":
        """Gather a list of Cuboid / Cylinder into arrays (cuboids first, each kind in list order)."""
        cubs = [p for p in primitives if isinstance(p, Cuboid)]
        cyls = [p for p in primitives if isinstance(p, Cylinder)]
        other = [p for p in primitives if not isinstance(p, (Cuboid, Cylinder))]
        if other:
            raise ValueError(f"primitives must be Cuboid or Cylinder, got {type(other[0]).__name__}")
        return cls(
            cuboid_centers=np.array([p.center for p in cubs]).reshape(-1, 3),
            cuboid_dims=np.array([p.dims for p in cubs]).reshape(-1, 3),
            cuboid_quats=np.array([p.quat for p in cubs]).reshape(-1, 4),
            cylinder_centers=np.array([p.center for p in cyls]).reshape(-1, 3),
            cylinder_radii=np.array([p.radius for p in cyls]).reshape(-1),
            cylinder_heights=np.array([p.height for p in cyls]).reshape(-1),
            cylinder_quats=np.array([p.quat for p in cyls]).reshape(-1, 4),
        )

    @classmethod
    def from_arrays(
        cls,
        cuboid_centers,
        cuboid_dims,
        cuboid_quats,
        cylinder_centers,
        cylinder_radii,
        cylinder_heights,
        cylinder_quats,
    ) -> "Obstacles":
        """From the (possibly padded) contract arrays of one scene; zero-size rows are dropped.

        A cuboid row is padding if any of its dims is 0; a cylinder row if its radius or height is 0.
        """
        cd = np.asarray(cuboid_dims, dtype=np.float64).reshape(-1, 3)
        keep_c = np.all(cd > 0, axis=-1)
        rr = np.asarray(cylinder_radii, dtype=np.float64).reshape(-1)
        hh = np.asarray(cylinder_heights, dtype=np.float64).reshape(-1)
        keep_y = (rr > 0) & (hh > 0)
        cq = np.asarray(cuboid_quats, dtype=np.float64).reshape(-1, 4)
        yq = np.asarray(cylinder_quats, dtype=np.float64).reshape(-1, 4)
        return cls(
            cuboid_centers=np.asarray(cuboid_centers, dtype=np.float64).reshape(-1, 3)[keep_c],
            cuboid_dims=cd[keep_c],
            cuboid_quats=cq[keep_c],
            cylinder_centers=np.asarray(cylinder_centers, dtype=np.float64).reshape(-1, 3)[keep_y],
            cylinder_radii=rr[keep_y],
            cylinder_heights=hh[keep_y],
            cylinder_quats=yq[keep_y],
        )

    def padded(self, num_cuboids: int, num_cylinders: int) -> dict[str, np.ndarray]:
        """The contract arrays padded to (C, ...) and (Y, ...) rows with zero-size primitives.

        Padding rows have zero centre, zero size and the identity quaternion (1, 0, 0, 0).
        Returns a dict keyed by :data:`ARRAY_NAMES` (float64); `Obstacles.from_arrays(**d)` inverts it.

        Raises:
            ValueError: if the scene has more cuboids or cylinders than the padded size.
        """
        c, y = self.num_cuboids, self.num_cylinders
        if num_cuboids < c or num_cylinders < y:
            raise ValueError(
                f"cannot pad {c} cuboids / {y} cylinders into {num_cuboids} / {num_cylinders} rows"
            )

        def pad(arr, n, fill_quat=False):
            out = np.zeros((n,) + arr.shape[1:])
            if fill_quat:
                out[:, 0] = 1.0
            out[: len(arr)] = arr
            return out

        return {
            "cuboid_centers": pad(self.cuboid_centers, num_cuboids),
            "cuboid_dims": pad(self.cuboid_dims, num_cuboids),
            "cuboid_quats": pad(self.cuboid_quats, num_cuboids, True),
            "cylinder_centers": pad(self.cylinder_centers, num_cylinders),
            "cylinder_radii": pad(self.cylinder_radii, num_cylinders),
            "cylinder_heights": pad(self.cylinder_heights, num_cylinders),
            "cylinder_quats": pad(self.cylinder_quats, num_cylinders, True),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The unpadded contract arrays keyed by :data:`ARRAY_NAMES`."""
        return {name: getattr(self, name) for name in ARRAY_NAMES}

    def primitives(self) -> list[Cuboid | Cylinder]:
        """The primitives as objects: cuboids first, then cylinders."""
        out: list[Cuboid | Cylinder] = [
            Cuboid(c, d, q) for c, d, q in zip(self.cuboid_centers, self.cuboid_dims, self.cuboid_quats)
        ]
        out += [
            Cylinder(c, r, h, q)
            for c, r, h, q in zip(self.cylinder_centers, self.cylinder_radii, self.cylinder_heights, self.cylinder_quats)
        ]
        return out

    def __add__(self, other: "Obstacles") -> "Obstacles":
        return Obstacles(**{n: np.concatenate([getattr(self, n), getattr(other, n)]) for n in ARRAY_NAMES})

    # ---- queries ------------------------------------------------------------------------------
    @property
    def num_cuboids(self) -> int:
        return len(self.cuboid_centers)

    @property
    def num_cylinders(self) -> int:
        return len(self.cylinder_centers)

    def __len__(self) -> int:
        return self.num_cuboids + self.num_cylinders

    def __eq__(self, other) -> bool:
        return isinstance(other, Obstacles) and all(
            np.array_equal(getattr(self, n), getattr(other, n)) for n in ARRAY_NAMES
        )

    __hash__ = object.__hash__

    def __repr__(self) -> str:
        return f"Obstacles({self.num_cuboids} cuboids, {self.num_cylinders} cylinders)"

    @property
    def cuboid_rotations(self) -> np.ndarray:
        """R_cuboid_in_base, (C, 3, 3)."""
        return quat_to_matrix(self.cuboid_quats).reshape(-1, 3, 3)

    @property
    def cylinder_rotations(self) -> np.ndarray:
        """R_cylinder_in_base, (Y, 3, 3)."""
        return quat_to_matrix(self.cylinder_quats).reshape(-1, 3, 3)

    def surface_areas(self) -> np.ndarray:
        """Surface area [m²] of each primitive, cuboids then cylinders, (C + Y,)."""
        a, b, c = self.cuboid_dims.T
        cub = 2 * (a * b + b * c + a * c)
        r, h = self.cylinder_radii, self.cylinder_heights
        return np.concatenate([cub, 2 * np.pi * r * (r + h)])

    def sdf_per_primitive(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) to each primitive -> (N, C + Y)."""
        p = _as_points(points)
        out = np.empty((len(p), len(self)))
        if self.num_cuboids:
            local = np.einsum("ncj,cjk->nck", p[:, None, :] - self.cuboid_centers[None], self.cuboid_rotations)
            out[:, : self.num_cuboids] = cuboid_sdf(local, self.cuboid_dims / 2)
        if self.num_cylinders:
            local = np.einsum("ncj,cjk->nck", p[:, None, :] - self.cylinder_centers[None], self.cylinder_rotations)
            out[:, self.num_cuboids :] = cylinder_sdf(local, self.cylinder_radii, self.cylinder_heights / 2)
        return out

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) to the union of all primitives -> (N,); +inf if empty."""
        p = _as_points(points)
        if len(self) == 0:
            return np.full(len(p), np.inf)
        return self.sdf_per_primitive(p).min(axis=1)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n points on the primitives' surfaces, allocated by area across all primitives, (n, 3)."""
        if len(self) == 0:
            raise ValueError("cannot sample the surface of an empty Obstacles")
        areas = self.surface_areas()
        if areas.sum() <= 0:
            raise ValueError("every primitive has zero surface area")
        counts = rng.multinomial(n, areas / areas.sum())
        parts = [prim.sample_surface(int(k), rng) for prim, k in zip(self.primitives(), counts) if k > 0]
        pts = np.concatenate(parts, axis=0)
        return pts[rng.permutation(len(pts))]

    def mesh(self):
        """One trimesh.Trimesh of every primitive (base frame)."""
        import trimesh

        meshes = [p.mesh() for p in self.primitives()]
        if not meshes:
            return trimesh.Trimesh()
        return trimesh.util.concatenate(meshes)
