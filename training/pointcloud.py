"""Fresh point clouds for whole batches of samples (compiled kernels; a numpy twin gives the same points).

A sample's cloud is ``[robot (2048) | obstacles (4096) | target (128)]`` × (x, y, z, label) float32,
labels 0 / 1 / 2, in the robot base frame [m].

* Robot points: a pool of link-local surface points (from :mod:`robot.surface`, area-weighted over
  the visual meshes) is split by link; each link gets a fixed share of the 2048 points in proportion
  to its pool share (its surface area), drawn uniformly with replacement per sample, and moved with
  the FK of the (noisy) configuration.
* Target points: a pool of gripper points in the ``right_gripper`` frame, 128 drawn per sample and
  moved to the target pose (the stream's ``target_points``: FK of the trajectory's final
  configuration, as the reference, by default; or the stored target pose).
* Obstacle points: every primitive is cut into planar or curved *faces* once per shard
  (:class:`FaceTable`: six rectangles per cuboid; two discs and a side per cylinder), each
  ``p = c + α a + β b + γ n``. Per sample, the points of each primitive are counted first
  (:meth:`FaceTable.primitive_counts`, by the allocation, :data:`OBSTACLE_ALLOCATIONS`):
  ``"reference"`` (default, the MπNets loader): primitive p gets
  c_p = ``int(area_p / Σ area × 4096) + 500`` points uniform on its surface and 4096 of their union
  are kept uniformly without replacement — drawn as the multivariate hypergeometric counts of that
  subset, then only the kept points (the same distribution), so small objects are seen;
  ``"area"``: a multinomial over the primitives by area. Each point of a primitive then picks a face
  by area and a uniform position on it.

Random bits (identical in the kernels of :mod:`training._kernels` and the numpy twin): the
generator draws the counts and 64-bit keys per sample and part; per-point bits are SplitMix64
outputs of a key (:func:`splitmix_stream`, output i = mix(key + (i + 1)·φ)). Robot/target point i:
pool row ⌊(x_i ≫ 32)·size / 2³²⌋. Obstacles (keys: face, point, retry): point i of a sample in
primitive order takes face Σ_t [r_i ≥ ⌊cumulative area share_t · 2³²⌋] with r_i half i & 1 (low
first) of face output i // 2; output point j (primitive by primitive, face by face) uses point
output x_j: a rectangle α, β = (bits 40–63, 16–39)·2⁻²⁴ − ½; a disc or side (X, Y) = bits 44–63,
24–43 on the odd grid (2a + 1 − 2²⁰)/2²⁰, rejected outside the unit disc (retry k: retry output
j·2²⁰ + k); a disc takes (X, Y), a side (X, Y)/|(X, Y)| and γ = bits 0–23 · 2⁻²⁴ − ½.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot.constants import FINGER_WIDTH
from robot.kinematics import EEF_INDEX, LINK_NAMES, check_finger_width, fk
from robot.transforms import quat_to_matrix
from training.sampling import _splitmix64

__all__ = [
    "NUM_ROBOT_POINTS",
    "NUM_OBSTACLE_POINTS",
    "NUM_TARGET_POINTS",
    "ROBOT_LABEL",
    "OBSTACLE_LABEL",
    "TARGET_LABEL",
    "FaceTable",
    "OBSTACLE_ALLOCATIONS",
    "TARGET_POINTS",
    "REFERENCE_EXTRA_POINTS",
    "PointCloudSampler",
    "robot_link_pool",
    "gripper_pool",
]

NUM_ROBOT_POINTS = 2048
NUM_OBSTACLE_POINTS = 4096
NUM_TARGET_POINTS = 128
ROBOT_LABEL, OBSTACLE_LABEL, TARGET_LABEL = 0.0, 1.0, 2.0

_RECT, _DISC, _SIDE = 0, 1, 2

#: How the obstacle points are shared among primitives (see the module docstring).
OBSTACLE_ALLOCATIONS = ("reference", "area")
#: Where the stream puts the 128 target (gripper) points: "final" = FK of the trajectory's final
#: configuration (the reference's choice, the default), "target" = the stored target pose.
TARGET_POINTS = ("final", "target")
#: Points every primitive gets on top of its area share under the "reference" allocation.
REFERENCE_EXTRA_POINTS = 500


@lru_cache(maxsize=2)
def robot_link_pool(n: int = 16384, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` link-local robot surface points (area-weighted over the visual meshes) and their link
    indices into LINK_NAMES, from :class:`robot.surface.RobotPointSampler`.

    Returns:
        local (n, 3) float64 [m] in each point's link frame, link (n,) int64. Read-only.
    """
    from robot.surface import RobotPointSampler

    return RobotPointSampler(num_points=n, seed=seed).link_points()


@lru_cache(maxsize=4)
def gripper_pool(n: int = 4096, seed: int = 0, finger_width: float = FINGER_WIDTH) -> np.ndarray:
    """(n, 3) hand + finger surface points in the ``right_gripper`` frame [m] (read-only), the fingers
    open by `finger_width` [m] each."""
    from robot.surface import RobotPointSampler

    return RobotPointSampler(num_gripper_points=n, seed=seed, finger_width=finger_width).gripper_local_points()


@dataclass(frozen=True)
class FaceTable:
    """The surface faces of every scene of a shard, padded to ``F`` faces per scene.

    Attributes:
        params: (S, F, 12) float32: c, a, b, n (3 each) of each face, base frame [m].
        kind: (S, F) int8: 0 rectangle, 1 disc, 2 cylinder side.
        area: (S, F) float64 [m²]; 0 for padding.
        primitive: (F,) int64: the primitive (cuboids first, then cylinders) each face belongs to;
            None: every face is its own primitive.
    """

    params: np.ndarray
    kind: np.ndarray
    area: np.ndarray
    primitive: np.ndarray | None = None

    def weights(self, scene: np.ndarray, n: int, allocation: str = "reference") -> np.ndarray:
        """Expected face shares (B, F) of the `n` points of each sample under an allocation
        (E[points on face f] / n; :meth:`sample` draws the counts by :meth:`primitive_counts`).

        "area": area / Σ area. "reference": primitive p (area A_p of S_p = Σ A) gets
        c_p = ⌊A_p / S_p · n⌋ + REFERENCE_EXTRA_POINTS points (0 for padding), spread over its faces
        by area; a point kept from the union lies on face f with probability c_f / Σ c.
        """
        if allocation not in OBSTACLE_ALLOCATIONS:
            raise ValueError(f"allocation must be one of {', '.join(OBSTACLE_ALLOCATIONS)}, got {allocation!r}")
        area = self.area[np.asarray(scene, dtype=np.int64)]  # (B, F)
        total = area.sum(1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError(f"scene rows {np.asarray(scene)[total[:, 0] <= 0].tolist()} have no obstacle surface")
        if allocation == "area":
            return area / total
        prim = self.primitive if self.primitive is not None else np.arange(self.num_faces)
        # faces of a primitive are contiguous: sums by reduceat, back to faces by a gather (no BLAS)
        starts = np.flatnonzero(np.concatenate([[True], prim[1:] != prim[:-1]]))
        prim_area = np.add.reduceat(area, starts, axis=1)  # (B, P)
        count = np.where(prim_area > 0, np.floor(prim_area / total * n) + REFERENCE_EXTRA_POINTS, 0.0)
        of_face = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, self.num_faces)))
        face_prim_area = prim_area[:, of_face]  # (B, F)
        w = count[:, of_face] * np.divide(area, face_prim_area, out=np.zeros_like(area), where=face_prim_area > 0)
        return w / w.sum(1, keepdims=True)

    def _structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-primitive face layout (cached): face0 (P,) first face, nface (P,) faces, prim_area
        (S, P) [m²], thresholds (S, P, max(nface) - 1) uint64 of the face choice within a
        primitive: face t is taken by a 32-bit uniform r with thresholds[t - 1] ≤ r < thresholds[t]
        (⌊cumulative area share × 2^32⌋; 2^32 past the primitive's last face)."""
        cached = self.__dict__.get("_struct")
        if cached is not None:
            return cached
        prim = self.primitive if self.primitive is not None else np.arange(self.num_faces)
        face0 = np.flatnonzero(np.concatenate([[True], prim[1:] != prim[:-1]])).astype(np.int64)
        nface = np.diff(np.append(face0, self.num_faces)).astype(np.int64)
        prim_area = np.add.reduceat(self.area, face0, axis=1) if self.num_faces else np.zeros((len(self.area), 0))
        m = int(nface.max(initial=1))
        slot = face0[:, None] + np.arange(m)[None, :]  # (P, m) faces of each primitive, padded
        valid = np.arange(m)[None, :] < nface[:, None]
        a = np.where(valid, self.area[:, np.minimum(slot, self.num_faces - 1)], 0.0)  # (S, P, m)
        cum = np.cumsum(a, axis=2)[..., :-1] / np.maximum(prim_area, 1e-300)[..., None]
        thresholds = np.floor(np.minimum(cum, 1.0) * 2.0**32).astype(np.uint64)
        thresholds[np.broadcast_to(~valid[None, :, 1:], thresholds.shape)] = np.uint64(1 << 32)
        cached = (face0, nface, prim_area, np.ascontiguousarray(thresholds))
        object.__setattr__(self, "_struct", cached)
        return cached

    def primitive_counts(self, scene: np.ndarray, n: int, rng: np.random.Generator,
                         allocation: str = "reference") -> np.ndarray:
        """Points (B, P) int64 of each primitive in each sample's `n` obstacle points (Σ = n).

        "area": one multinomial with the primitives' area shares (each point uniform on the whole
        surface). "reference": the multivariate hypergeometric counts of a uniform n-subset of
        the union of c_p = ⌊A_p / Σ A · n⌋ + REFERENCE_EXTRA_POINTS points per primitive — exactly
        the counts the reference gets by drawing all Σ c_p points and keeping n of them without
        replacement — drawn by halving (:func:`_split_hypergeometric`: the points kept of a block of
        primitives are hypergeometric, and given them the block's halves split the same way).

        Raises:
            ValueError: unknown allocation, or a scene with no obstacle surface.
        """
        if allocation not in OBSTACLE_ALLOCATIONS:
            raise ValueError(f"allocation must be one of {', '.join(OBSTACLE_ALLOCATIONS)}, got {allocation!r}")
        scene = np.asarray(scene, dtype=np.int64)
        area = self._structure()[2][scene]  # (B, P)
        total = area.sum(1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError(f"scene rows {scene[total[:, 0] <= 0].tolist()} have no obstacle surface")
        if allocation == "area":
            return rng.multinomial(n, area / total)
        union = np.where(area > 0, np.floor(area / total * n) + REFERENCE_EXTRA_POINTS, 0.0).astype(np.int64)
        return _split_hypergeometric(union, n, rng)

    @property
    def planes(self) -> np.ndarray:
        """(12, S·F) float32: the parameters plane by plane (cached)."""
        cached = self.__dict__.get("_planes")
        if cached is None:
            cached = np.ascontiguousarray(self.params.reshape(-1, 12).T)
            object.__setattr__(self, "_planes", cached)
        return cached

    @property
    def num_faces(self) -> int:
        return int(self.params.shape[1])

    @classmethod
    def from_arrays(
        cls,
        cuboid_centers: np.ndarray,
        cuboid_dims: np.ndarray,
        cuboid_quats: np.ndarray,
        cylinder_centers: np.ndarray,
        cylinder_radii: np.ndarray,
        cylinder_heights: np.ndarray,
        cylinder_quats: np.ndarray,
    ) -> "FaceTable":
        """Build from the contract's padded scene arrays (S, C, ...) and (S, Y, ...)."""
        cc = np.asarray(cuboid_centers, np.float64)
        cd = np.asarray(cuboid_dims, np.float64)
        cq = np.asarray(cuboid_quats, np.float64)
        yc = np.asarray(cylinder_centers, np.float64)
        yr = np.asarray(cylinder_radii, np.float64)
        yh = np.asarray(cylinder_heights, np.float64)
        yq = np.asarray(cylinder_quats, np.float64)
        s, c = cc.shape[:2]
        y = yc.shape[1]
        cq = np.where(np.linalg.norm(cq, axis=-1, keepdims=True) > 0, cq, [1.0, 0, 0, 0])
        yq = np.where(np.linalg.norm(yq, axis=-1, keepdims=True) > 0, yq, [1.0, 0, 0, 0])
        rc = quat_to_matrix(cq.reshape(-1, 4)).reshape(s, c, 3, 3)  # columns: local axes in base
        ry = quat_to_matrix(yq.reshape(-1, 4)).reshape(s, y, 3, 3)

        # Cuboids: face (axis k, sign ±): centre c ± (d_k/2) e_k, edges d_i e_i and d_j e_j.
        faces_c, areas_c = [], []
        for k in range(3):
            i, j = [m for m in range(3) if m != k]
            ei = rc[..., :, i] * cd[..., i : i + 1]
            ej = rc[..., :, j] * cd[..., j : j + 1]
            off = rc[..., :, k] * (cd[..., k : k + 1] / 2)
            for sign in (1.0, -1.0):
                faces_c.append(np.concatenate([cc + sign * off, ei, ej, np.zeros_like(ei)], axis=-1))
                areas_c.append(cd[..., i] * cd[..., j])
        empty_c = np.any(cd <= 0, axis=-1)
        # Cylinders: caps at ±h/2 along z (radius vectors r·x, r·y) and the side (n = h·z).
        x, yy, z = ry[..., :, 0], ry[..., :, 1], ry[..., :, 2]
        r = yr[..., None]
        faces_y, areas_y, kinds_y = [], [], []
        for sign in (1.0, -1.0):
            faces_y.append(np.concatenate([yc + sign * z * (yh[..., None] / 2), r * x, r * yy, np.zeros_like(x)], -1))
            areas_y.append(np.pi * yr**2)
            kinds_y.append(_DISC)
        faces_y.append(np.concatenate([yc, r * x, r * yy, z * yh[..., None]], -1))
        areas_y.append(2 * np.pi * yr * yh)
        kinds_y.append(_SIDE)
        empty_y = (yr <= 0) | (yh <= 0)

        params = np.concatenate([np.stack(faces_c, 2).reshape(s, 6 * c, 12), np.stack(faces_y, 2).reshape(s, 3 * y, 12)], 1)
        area_c = np.where(empty_c[..., None], 0.0, np.stack(areas_c, 2)).reshape(s, 6 * c)
        area_y = np.where(empty_y[..., None], 0.0, np.stack(areas_y, 2)).reshape(s, 3 * y)
        kind = np.concatenate(
            [np.full((s, 6 * c), _RECT, np.int8), np.broadcast_to(np.array(kinds_y, np.int8), (s, y, 3)).reshape(s, 3 * y)],
            1,
        )
        primitive = np.concatenate([np.repeat(np.arange(c), 6), c + np.repeat(np.arange(y), 3)]).astype(np.int64)
        return cls(params=params.astype(np.float32), kind=kind, area=np.concatenate([area_c, area_y], 1),
                   primitive=primitive)

    def sample(
        self,
        scene: np.ndarray,
        n: int,
        rng: np.random.Generator,
        out: np.ndarray | None = None,
        fast: bool | None = None,
        allocation: str = "area",
        label: float = OBSTACLE_LABEL,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """``n`` surface points per sample, shared among primitives by `allocation`
        (:meth:`primitive_counts`), each uniform on its primitive's surface (face by area, then
        uniform on the face).

        Args:
            scene: (B,) scene rows of this table.
            n: points per sample.
            rng: random generator (the primitive counts and one 64-bit key per sample).
            out: optional (B, n, 3) float32 array (may be a strided view) to write into, or
                (B, n, 4): the 4th column is set to `label`.
            fast: use the compiled kernel (default: when numba is importable); both paths use
                the same random numbers and give the same points.
            allocation: "area" (exactly area-weighted) or "reference" (per primitive
                int(area share × n) + 500, then n from their union without replacement).
            label: the 4th column's value when `out` has one.
            rows: optional (B,) rows of `out` (then required) that the samples go to (default
                0..B-1): a chunk's clouds can be written straight into their final order.

        Returns:
            (B, n, 3) float32 points [m] (or `out`), laid out primitive by primitive.

        Raises:
            ValueError: a scene has no obstacle surface at all.
        """
        scene = np.asarray(scene, dtype=np.int64)
        counts = self.primitive_counts(scene, n, rng, allocation)  # (B, P)
        keys = rng.integers(0, 2**64, size=(len(scene), 3), dtype=np.uint64)  # face, point, retry streams
        out, rows = _destination(out, rows, len(scene), n)
        face0, nface, _, thresholds = self._structure()
        kernels = _kernels(fast)
        if kernels is not None:
            kernels.obstacle_points(self.planes, self.kind.reshape(-1), face0, nface, thresholds, scene, counts,
                                    keys, self.num_faces, np.float32(label), rows, out)
            return out
        faces = self._point_faces(scene, counts, keys[:, 0], n)
        alpha, beta, gamma = _face_coordinates(self.kind.reshape(-1)[faces], keys[:, 1:], n)
        prm = np.take(self.planes, faces, axis=1)  # (12, B·n)
        got = np.empty((len(scene), n, out.shape[-1]), np.float32)
        for k in range(3):
            x = prm[k] + alpha * prm[3 + k]
            x += beta * prm[6 + k]
            x += gamma * prm[9 + k]
            got[..., k] = x.reshape(len(scene), n)
        got[..., 3:] = label
        out[rows] = got
        return out

    def _point_faces(self, scene: np.ndarray, counts: np.ndarray, face_keys: np.ndarray, n: int) -> np.ndarray:
        """(B·n,) face rows (of :attr:`planes`) of the points in output order (sample, primitive,
        face): the numpy twin of the kernel's face choice (point i of a sample in primitive order
        takes half i & 1 of output i // 2 of its face stream, the low half first)."""
        b, p = counts.shape
        face0, nface, _, thresholds = self._structure()
        m = thresholds.shape[2] + 1
        slot = np.repeat(np.arange(b * p), counts.ravel())  # (B·n,) sample·P + primitive, in primitive order
        halves = splitmix_stream(face_keys, (n + 1) // 2)
        r = np.stack([halves & np.uint64(0xFFFFFFFF), halves >> np.uint64(32)], axis=2).reshape(b, -1)[:, :n].ravel()
        slot_th = thresholds[scene][:, :p].reshape(b * p, m - 1)
        face = slot * m  # the point's (sample, primitive, face) slot, face added column by column
        for t in range(m - 1):
            face += r >= np.repeat(slot_th[:, t], counts.ravel())
        per_face = np.bincount(face, minlength=b * p * m)  # (B·P·m,) in output order
        slots = np.arange(b * p * m)
        s_of, p_of, f_of = slots // (p * m), (slots // m) % p, slots % m
        return np.repeat(scene[s_of] * self.num_faces + face0[p_of] + f_of, per_face)


def _split_hypergeometric(union: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Multivariate hypergeometric counts (B, P) of a uniform `n`-subset (without replacement) of
    union[b, p] items of each kind p (Σ_p union ≥ n), in ⌈log₂ P⌉ vectorised draws: the kinds are
    padded to a power of two and every block's kept count is split between its halves by
    k_left ~ Hypergeometric(size_left, size_right, k_block) (exact: a uniform subset's count in a
    block is hypergeometric, and given it the block's points are a uniform subset of the block)."""
    b, p = union.shape
    width = 1 << max(0, (p - 1).bit_length())
    sizes = np.zeros((b, width), np.int64)
    sizes[:, :p] = union
    kept = np.full((b, 1), int(n), np.int64)
    while kept.shape[1] < width:
        halves = sizes.reshape(b, 2 * kept.shape[1], -1).sum(2)  # (B, 2G): sizes of the blocks' halves
        left = rng.hypergeometric(halves[:, 0::2], halves[:, 1::2], kept)
        kept = np.stack([left, kept - left], axis=2).reshape(b, -1)
    return kept[:, :p]


def _destination(out: np.ndarray | None, rows: np.ndarray | None, b: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(out, rows): a fresh (B, n, 3) array and 0..B-1 by default; `rows` need an `out`."""
    if out is None:
        if rows is not None:
            raise ValueError("rows need an out array to write into")
        out = np.empty((b, n, 3), np.float32)
    if rows is None:
        if out.shape[0] != b:
            raise ValueError(f"out has {out.shape[0]} rows for {b} samples (give rows= to scatter)")
        rows = np.arange(b, dtype=np.int64)
    rows = np.asarray(rows, np.int64)
    if rows.shape != (b,) or out.shape[1] != n or out.shape[2] not in (3, 4):
        raise ValueError(f"out must be (R, {n}, 3 or 4) with rows (B={b},), got {out.shape} and {rows.shape}")
    if b and (rows.min() < 0 or rows.max() >= out.shape[0]):
        raise ValueError(f"rows must lie in [0, {out.shape[0]})")
    return out, rows


def _splitmix_at(keys: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Output `index` of each key's SplitMix64 stream, mix(key + (index + 1)·φ), elementwise (uint64)."""
    with np.errstate(over="ignore"):
        return _splitmix64(np.asarray(keys, np.uint64) + np.uint64(0x9E3779B97F4A7C15) * np.asarray(index, np.uint64))


def _centred20(a: np.ndarray) -> np.ndarray:
    """20-bit integers -> the odd grid points (2a + 1 − 2^20) / 2^20 in (−1, 1), float32 (exact)."""
    return (a.astype(np.int64) * 2 + 1 - (1 << 20)).astype(np.float32) * np.float32(2.0**-20)


def _face_coordinates(kind: np.ndarray, keys: np.ndarray, n: int):
    """(α, β, γ) float32 (B·n,) of points on faces of `kind` (B·n,) in output order (the numpy
    twin of the kernel; bit layout in the module docstring). keys (B, 2): point, retry streams."""
    b = len(keys)
    x = splitmix_stream(keys[:, 0], n).ravel()
    alpha = (x >> np.uint64(40)).astype(np.float32) * np.float32(2.0**-24) - np.float32(0.5)
    beta = ((x >> np.uint64(16)) & np.uint64(0xFFFFFF)).astype(np.float32) * np.float32(2.0**-24) - np.float32(0.5)
    gamma = np.zeros(b * n, np.float32)
    todo = np.flatnonzero(kind != _RECT)
    j = (todo % max(n, 1)).astype(np.uint64)
    bits, k = x[todo], 0
    while todo.size:  # rejection rounds: (X, Y) uniform in the unit disc
        xx, yy = _centred20(bits >> np.uint64(44)), _centred20((bits >> np.uint64(24)) & np.uint64(0xFFFFF))
        ok = xx * xx + yy * yy < np.float32(1.0)
        done = todo[ok]
        alpha[done], beta[done] = xx[ok], yy[ok]
        gamma[done] = (bits[ok] & np.uint64(0xFFFFFF)).astype(np.float32) * np.float32(2.0**-24) - np.float32(0.5)
        todo, j, k = todo[~ok], j[~ok], k + 1
        bits = _splitmix_at(keys[todo // max(n, 1), 1], j * np.uint64(1 << 20) + np.uint64(k))
    side = np.flatnonzero(kind == _SIDE)
    rho = np.sqrt(alpha[side] * alpha[side] + beta[side] * beta[side])
    alpha[side], beta[side] = alpha[side] / rho, beta[side] / rho
    gamma[kind == _DISC] = 0.0
    return alpha, beta, gamma


def _kernels(fast: bool | None):
    """The numba kernels module, or None for the numpy path."""
    if fast is False:
        return None
    try:
        from training import _kernels as kernels
    except ImportError:
        if fast:
            raise
        return None
    return kernels


class PointCloudSampler:
    """Builds ``(B, 6272, 4)`` clouds: robot at q, obstacles of each scene, gripper at the target.

    Args:
        num_robot, num_obstacle, num_target: points per part (paper: 2048, 4096, 128).
        robot_pool: optional (local (P, 3), link (P,)) link-local points; default
            :func:`robot_link_pool`.
        target_pool: optional (Q, 3) points in the right_gripper frame; default :func:`gripper_pool`
            at `finger_width`.
        finger_width: opening of each finger [m] of the robot points (the finger links' FK) and of
            the default target pool; a dataset's value is ``schemas.reader``'s finger width (0.025
            for datasets that do not record one).
        obstacle_allocation: one of :data:`OBSTACLE_ALLOCATIONS` ("reference", the default, or "area").
        fast: use the compiled (numba) kernels; default: when numba is importable. Both paths draw
            the same random numbers and give the same clouds (to float32 rounding).
    """

    def __init__(
        self,
        num_robot: int = NUM_ROBOT_POINTS,
        num_obstacle: int = NUM_OBSTACLE_POINTS,
        num_target: int = NUM_TARGET_POINTS,
        robot_pool: tuple[np.ndarray, np.ndarray] | None = None,
        target_pool: np.ndarray | None = None,
        fast: bool | None = None,
        obstacle_allocation: str = "reference",
        *,
        finger_width: float = FINGER_WIDTH,
    ):
        if obstacle_allocation not in OBSTACLE_ALLOCATIONS:
            raise ValueError(
                f"obstacle_allocation must be one of {', '.join(OBSTACLE_ALLOCATIONS)}, got {obstacle_allocation!r}"
            )
        self.obstacle_allocation = obstacle_allocation
        if min(num_robot, num_obstacle, num_target) < 0:
            raise ValueError(f"point counts must be >= 0, got {num_robot}, {num_obstacle}, {num_target}")
        self.num_robot, self.num_obstacle, self.num_target = num_robot, num_obstacle, num_target
        self.finger_width = check_finger_width(finger_width)
        local, link = robot_pool if robot_pool is not None else robot_link_pool()
        local = np.asarray(local, np.float64)
        link = np.asarray(link, np.int64)
        links = np.unique(link)
        share = np.array([np.sum(link == k) for k in links], dtype=np.float64)
        counts = _largest_remainder(share / share.sum(), num_robot)
        self._links = [
            (int(k), local[link == k].astype(np.float32), int(m)) for k, m in zip(links, counts) if m > 0
        ]
        self._target = np.asarray(
            target_pool if target_pool is not None else gripper_pool(finger_width=self.finger_width), np.float32
        )
        self.fast = fast
        # flat layout of the link pools for the compiled path
        self._pool = np.ascontiguousarray(np.concatenate([p for _, p, _ in self._links]), dtype=np.float32)
        sizes = np.array([len(p) for _, p, _ in self._links], dtype=np.int64)
        self._seg_size = sizes
        self._seg_start = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._seg_frame = np.array([k for k, _, _ in self._links], dtype=np.int64)
        self._seg_count = np.array([m for _, _, m in self._links], dtype=np.int64)
        self._seg_out = np.concatenate([[0], np.cumsum(self._seg_count)[:-1]]).astype(np.int64)

    @property
    def num_points(self) -> int:
        return self.num_robot + self.num_obstacle + self.num_target

    def labels(self) -> np.ndarray:
        """(N,) float32 label of each point slot."""
        return np.concatenate(
            [
                np.full(self.num_robot, ROBOT_LABEL, np.float32),
                np.full(self.num_obstacle, OBSTACLE_LABEL, np.float32),
                np.full(self.num_target, TARGET_LABEL, np.float32),
            ]
        )

    def robot(self, q: np.ndarray, rng: np.random.Generator, out: np.ndarray | None = None, frames=None,
              rows: np.ndarray | None = None) -> np.ndarray:
        """Robot surface points at configurations q (B, 7) [rad] -> (B, num_robot, 3) float32
        (or `out`, (R, num_robot, 3 or 4): a 4th column gets ROBOT_LABEL; sample b goes to row
        rows[b], default b).

        Link k's share of the points is drawn (with replacement, uniformly) from its pool: point i
        of a sample takes row ⌊(x_i >> 32) · pool size / 2^32⌋ for x_i the i-th output of the
        sample's key stream (one key per sample from `rng`, :func:`splitmix_stream`).
        """
        if frames is None:
            frames = fk(q, self.finger_width)
        frames = np.ascontiguousarray(frames, dtype=np.float32)
        out, rows = _destination(out, rows, frames.shape[0], self.num_robot)
        keys = rng.integers(0, 2**64, size=frames.shape[0], dtype=np.uint64)
        return self._link_points(self._pool, self._seg_start, self._seg_size, self._seg_frame, self._seg_out,
                                 self._seg_count, keys, frames, ROBOT_LABEL, rows, out)

    def _link_points(self, pool, seg_start, seg_size, seg_frame, seg_out, seg_count, keys, frames, label, rows, out):
        """Pool rows moved by their segment's frame (the layout of ``_kernels.link_points``)."""
        kernels = _kernels(self.fast)
        if kernels is not None:
            kernels.link_points(pool, seg_start, seg_size, seg_frame, seg_out, seg_count, keys, frames,
                                np.float32(label), rows, out)
            return out
        got = np.empty((len(keys), out.shape[1], out.shape[2]), np.float32)
        bits = splitmix_stream(keys, out.shape[1]) >> np.uint64(32)  # (B, N)
        for s in range(len(seg_start)):
            lo, m, k = int(seg_out[s]), int(seg_count[s]), int(seg_frame[s])
            idx = ((bits[:, lo : lo + m] * np.uint64(seg_size[s])) >> np.uint64(32)).astype(np.int64) + seg_start[s]
            pts = np.take(pool, idx, axis=0)  # (B, m, 3)
            r = frames[:, k, :3, :]  # (B, 3, 4)
            for c in range(3):
                v = pts[..., 0] * r[:, c, 0, None]
                v += pts[..., 1] * r[:, c, 1, None]
                v += pts[..., 2] * r[:, c, 2, None]
                v += r[:, c, 3, None]
                got[:, lo : lo + m, c] = v
        got[..., 3:] = label
        out[rows] = got
        return out

    def target(self, target_frames: np.ndarray, rng: np.random.Generator, out: np.ndarray | None = None,
               rows: np.ndarray | None = None) -> np.ndarray:
        """Gripper points at right_gripper poses (B, 4, 4) -> (B, num_target, 3) float32 (or `out`,
        (R, num_target, 3 or 4): a 4th column gets TARGET_LABEL; sample b goes to row rows[b]);
        each point a uniform row of the gripper pool, drawn as the robot's (one key per sample)."""
        t = np.ascontiguousarray(np.asarray(target_frames, np.float32)[:, None])  # (B, 1, 4, 4)
        out, rows = _destination(out, rows, t.shape[0], self.num_target)
        keys = rng.integers(0, 2**64, size=t.shape[0], dtype=np.uint64)
        one = np.zeros(1, np.int64)
        return self._link_points(self._target, one, np.array([len(self._target)], np.int64), one, one,
                                 np.array([self.num_target], np.int64), keys, t, TARGET_LABEL, rows, out)

    def sample(
        self,
        q: np.ndarray,
        target_frames: np.ndarray,
        faces: FaceTable,
        scene: np.ndarray,
        rng: np.random.Generator,
        out: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Whole clouds (B, num_points, 4) float32 for configurations q (B, 7) [rad].

        Args:
            q: (B, 7) configurations the robot points are sampled at.
            target_frames: (B, 4, 4) T_right_gripper_in_base of each sample's target.
            faces: the shard's face table; ``scene`` (B,) indexes its scenes.
            rng: random generator (all randomness of the points).
            out: optional (R, num_points, 4) float32 array to fill.
            rows: optional (B,) rows of `out` (then required) the samples go to, default 0..B-1.
        """
        nr, no = self.num_robot, self.num_obstacle
        if out is None:
            if rows is not None:
                raise ValueError("rows need an out array to write into")
            out = np.empty((q.shape[0], self.num_points, 4), np.float32)
        # each part writes its xyz and label columns in one pass, straight into rows[b]
        self.robot(q, rng, out=out[:, :nr], rows=rows)
        faces.sample(scene, no, rng, out=out[:, nr : nr + no], fast=self.fast, allocation=self.obstacle_allocation,
                     rows=rows)
        self.target(target_frames, rng, out=out[:, nr + no :], rows=rows)
        return out


def splitmix_stream(keys: np.ndarray, count: int) -> np.ndarray:
    """(B, count) uint64: outputs 0..count-1 of SplitMix64 seeded with each key (output i =
    mix(key + (i + 1)·0x9E3779B97F4A7C15)), the per-point random bits of the point clouds (the
    compiled kernels compute the same numbers inline)."""
    keys = np.asarray(keys, np.uint64)
    with np.errstate(over="ignore"):
        return _splitmix64(keys[:, None] + np.uint64(0x9E3779B97F4A7C15) * np.arange(count, dtype=np.uint64)[None, :])


def _largest_remainder(share: np.ndarray, total: int) -> np.ndarray:
    raw = share * total
    counts = np.floor(raw).astype(np.int64)
    rest = total - counts.sum()
    counts[np.argsort(-(raw - counts), kind="stable")[:rest]] += 1
    return counts


def right_gripper_frames(q: np.ndarray) -> np.ndarray:
    """T_right_gripper_in_base for configurations (B, 7) -> (B, 4, 4)."""
    return fk(q)[:, EEF_INDEX]


