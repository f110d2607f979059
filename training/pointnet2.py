"""PointNet++ building blocks in plain torch: farthest point sampling, ball query, set abstraction.

Semantics follow the CUDA ``pointnet2_ops`` that the reference MπNets model uses, so no extension
build is needed and CPU and GPU give the same answer:

* :func:`farthest_point_sample` starts from point 0 and repeatedly takes the point farthest from
  the points chosen so far (ties go to the lowest index).
* :func:`ball_query` returns, for every centre, the first ``nsample`` point indices (in index
  order) whose squared distance is ``< radius²``; when fewer exist the list is padded with the first
  one found. The centre is one of the points, so at least one is always found.
* :class:`SetAbstraction` groups neighbours, subtracts the centre from their xyz, concatenates
  xyz with the point features (``use_xyz``), runs a shared MLP of 1×1 convolutions with ReLU, and
  max-pools over the neighbours. With ``npoint=None`` it groups all points (no centring).

Shapes: xyz (B, N, 3) [m], features (B, C, N).

On the CPU both run as compiled loops (:mod:`training._pointnet2_kernels`: the ball query stops at
a centre's ``nsample``-th neighbour instead of computing all B·S·N distances; 3–10× faster); on
other devices, or with ``compiled=False``, as the torch tensor code below. Both give the same indices
(tests/training/test_model.py).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from training._pointnet2_kernels import ball_query_kernel, fps_kernel

__all__ = ["farthest_point_sample", "ball_query", "gather_points", "SetAbstraction"]


def _use_compiled(xyz: torch.Tensor, compiled: bool | None) -> bool:
    return xyz.device.type == "cpu" if compiled is None else bool(compiled)


def _as_f32(x: torch.Tensor):
    return np.ascontiguousarray(x.detach().to("cpu", torch.float32).numpy())


def farthest_point_sample(xyz: torch.Tensor, npoint: int, compiled: bool | None = None) -> torch.Tensor:
    """Indices of ``npoint`` farthest-point samples of each cloud.

    Args:
        xyz: (B, N, 3) points.
        npoint: number of points to pick, ≤ N.
        compiled: the numba loop (None: on CPU tensors) or the torch code.

    Returns:
        (B, npoint) int64 indices; the first is always 0.
    """
    b, n, _ = xyz.shape
    if npoint > n:
        raise ValueError(f"npoint {npoint} exceeds the {n} points of the cloud")
    if _use_compiled(xyz, compiled):
        return torch.from_numpy(fps_kernel(_as_f32(xyz), int(npoint))).to(xyz.device)
    # Planar layout: summing three (B, N) planes is ~10x faster than .sum(-1) over a size-3 axis.
    planes = xyz.detach().float().permute(2, 0, 1).contiguous()  # (3, B, N)
    out = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    min_d2 = torch.full((b, n), float("inf"), device=xyz.device)
    last = torch.zeros(b, 1, dtype=torch.long, device=xyz.device)
    d2 = torch.empty_like(min_d2)
    tmp = torch.empty_like(min_d2)
    for i in range(1, npoint):
        torch.sub(planes[0], torch.gather(planes[0], 1, last), out=d2)
        d2.square_()
        for j in (1, 2):
            torch.sub(planes[j], torch.gather(planes[j], 1, last), out=tmp)
            d2.addcmul_(tmp, tmp)
        torch.minimum(min_d2, d2, out=min_d2)
        last = torch.argmax(min_d2, dim=1, keepdim=True)  # first maximum on ties
        out[:, i : i + 1] = last
    return out


def gather_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """values (B, N, C) gathered by idx (B, *S) -> (B, *S, C)."""
    b = values.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(values, 1, flat[..., None].expand(-1, -1, values.shape[-1]))
    return out.reshape(*idx.shape, values.shape[-1])


def ball_query(
    xyz: torch.Tensor, centres: torch.Tensor, radius: float, nsample: int, chunk_elems: int = 1 << 24,
    compiled: bool | None = None,
) -> torch.Tensor:
    """First ``nsample`` neighbours (in index order) within ``radius`` of each centre.

    Args:
        xyz: (B, N, 3) points.
        centres: (B, S, 3) query centres (normally a subset of ``xyz``).
        radius: ball radius [m]; a point counts when its squared distance is < radius².
        nsample: neighbours per centre.
        chunk_elems: bound on B·S_chunk·N elements held at once (torch code; memory, not results).
        compiled: the numba loop (None: on CPU tensors) or the torch code.

    Returns:
        (B, S, nsample) int64 indices into N, padded with the first neighbour found
        (index 0 if a centre had none, which cannot happen when centres are points of xyz).
    """
    if _use_compiled(xyz, compiled):
        idx = ball_query_kernel(_as_f32(xyz), _as_f32(centres), float(radius) * float(radius), int(nsample))
        return torch.from_numpy(idx).to(xyz.device)
    b, n, _ = xyz.shape
    s = centres.shape[1]
    xyz = xyz.detach().float()
    centres = centres.detach().float()
    k = min(nsample, n)
    step = max(1, chunk_elems // max(1, b * n))
    r2 = radius * radius
    ar = torch.arange(n, device=xyz.device, dtype=torch.int32)
    px = xyz.permute(2, 0, 1)[:, :, None, :]  # (3, B, 1, N)
    pieces = []
    for lo in range(0, s, step):
        c = centres[:, lo : lo + step]
        # |x - c|² computed directly (not by the dot-product expansion) so that points on the
        # ball's boundary are classified the same way whatever the chunking.
        d2 = (px[0] - c[..., 0:1]).square_()  # (B, s, N)
        d2.add_((px[1] - c[..., 1:2]).square_()).add_((px[2] - c[..., 2:3]).square_())
        key = torch.where(d2 < r2, ar, torch.full_like(ar, n))
        first = torch.topk(key, k, dim=-1, largest=False, sorted=True).values  # ascending indices
        pad = first[..., :1].where(first[..., :1] < n, torch.zeros_like(first[..., :1]))
        first = torch.where(first < n, first, pad)
        pieces.append(first.long())
    out = torch.cat(pieces, dim=1)
    if k < nsample:
        out = torch.cat([out, out[..., :1].expand(-1, -1, nsample - k)], dim=-1)
    return out


class SetAbstraction(nn.Module):
    """One PointNet++ set-abstraction layer (single scale).

    Args:
        mlp: channel sizes of the shared MLP; ``mlp[0]`` is the point-feature width *without* the
            3 xyz channels, which are added (``use_xyz``), as in pointnet2_ops.
        npoint: centres picked by farthest point sampling, or None to group all points.
        radius: ball radius [m] (ignored when ``npoint`` is None).
        nsample: neighbours per centre (ignored when ``npoint`` is None).
    """

    def __init__(self, mlp: list[int], npoint: int | None = None, radius: float = 0.0, nsample: int = 0):
        super().__init__()
        if npoint is not None and (radius <= 0 or nsample <= 0):
            raise ValueError(f"radius and nsample must be > 0 with npoint={npoint}, got {radius}, {nsample}")
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        layers: list[nn.Module] = []
        widths = [mlp[0] + 3] + list(mlp[1:])
        for cin, cout in zip(widths[:-1], widths[1:]):
            layers += [nn.Conv2d(cin, cout, kernel_size=1, bias=True), nn.ReLU(inplace=True)]
        self.mlp = nn.Sequential(*layers)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
        """xyz (B, N, 3), features (B, C, N) -> (new_xyz (B, S, 3) or None, new_features (B, C', S))."""
        if self.npoint is None:
            grouped = torch.cat([xyz.transpose(1, 2), features], dim=1)[..., None]  # (B, 3+C, N, 1)
            return None, self.mlp(grouped).amax(dim=2)  # (B, C', 1)
        idx = farthest_point_sample(xyz, self.npoint)
        new_xyz = gather_points(xyz, idx)  # (B, S, 3)
        nbr = ball_query(xyz, new_xyz, self.radius, self.nsample)  # (B, S, K)
        grouped_xyz = gather_points(xyz, nbr) - new_xyz[:, :, None, :]  # (B, S, K, 3)
        grouped_feat = gather_points(features.transpose(1, 2), nbr)  # (B, S, K, C)
        grouped = torch.cat([grouped_xyz, grouped_feat], dim=-1).permute(0, 3, 1, 2)  # (B, 3+C, S, K)
        return new_xyz, self.mlp(grouped).amax(dim=-1)  # (B, C', S)
