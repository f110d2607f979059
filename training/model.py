"""The MπNets policy (Fishman et al., 2022, appendix D): PointNet++ encoder + MLPs.

``MotionPolicyNetwork()(point_cloud (B, N, 4), configuration (B, 7)) -> (B, 7)``: the normalised
displacement; the next normalised configuration is ``clamp(configuration + output, -1, 1)``.

Architecture (the defaults, :data:`PAPER`): set abstraction 1 — FPS to 512 centres, ≤ 128
neighbours within 5 cm, PointNet [1+3, 64, 64, 64]; set abstraction 2 — 128 centres, ≤ 128 within
30 cm, [64+3, 128, 128, 256]; set abstraction 3 — all points, [256+3, 512, 512, 1024]; then fully
connected 1024 → 4096 → 2048 → 2048 with GroupNorm(16) and LeakyReLU between the layers. The
configuration encoder maps 7 → 64 through hidden widths 32, 64, 128, 128; the decoder maps
2048 + 64 = 2112 → 7 through 512, 256, 128. That is 19.07 M parameters, the paper's "19 million".
The appendix text lists the fully connected widths as "4,096, 4,096, and 2,048", which would make
29.6 M; the reference code (and the parameter count) has 4096 → 2048 → 2048, which we follow.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from training.pointnet2 import SetAbstraction

__all__ = ["PolicyConfig", "MotionPolicyNetwork", "POLICY_CONFIGS", "policy_config", "PAPER", "TINY"]


@dataclass(frozen=True)
class PolicyConfig:
    """Sizes of the policy network. The defaults are the paper's architecture."""

    # (npoint, radius [m], nsample) of the two sampled set abstractions.
    sa1: tuple[int, float, int] = (512, 0.05, 128)
    sa2: tuple[int, float, int] = (128, 0.3, 128)
    # Shared-MLP widths of the three set abstractions (first entry: input features without xyz).
    sa1_mlp: tuple[int, ...] = (1, 64, 64, 64)
    sa2_mlp: tuple[int, ...] = (64, 128, 128, 256)
    sa3_mlp: tuple[int, ...] = (256, 512, 512, 1024)
    # Output widths of the fully connected layers after the set abstractions (last = embedding).
    fc: tuple[int, ...] = (4096, 2048, 2048)
    # GroupNorm groups between the fully connected layers.
    groups: int = 16
    # Hidden widths of the configuration encoder (7 -> ... -> config_embedding).
    config_hidden: tuple[int, ...] = (32, 64, 128, 128)
    config_embedding: int = 64
    # Hidden widths of the displacement decoder (embedding + config_embedding -> ... -> 7).
    decoder_hidden: tuple[int, ...] = (512, 256, 128)

    def __post_init__(self):
        for name in ("sa1", "sa2"):
            npoint, radius, nsample = getattr(self, name)
            if npoint <= 0 or radius <= 0 or nsample <= 0:
                raise ValueError(f"{name} must be (npoint > 0, radius > 0, nsample > 0), got {getattr(self, name)}")
        if self.sa2[0] > self.sa1[0]:
            raise ValueError(f"sa2 npoint {self.sa2[0]} exceeds sa1 npoint {self.sa1[0]}")
        if self.sa1_mlp[0] != 1:
            raise ValueError(f"sa1_mlp must start with 1 (the label channel), got {self.sa1_mlp}")
        if self.sa2_mlp[0] != self.sa1_mlp[-1] or self.sa3_mlp[0] != self.sa2_mlp[-1]:
            raise ValueError("each set abstraction's input width must equal the previous output width")
        if any(w % self.groups for w in self.fc[:-1]):
            raise ValueError(f"fc widths {self.fc[:-1]} must be divisible by groups={self.groups}")


#: The paper's architecture (≈ 19 M parameters).
PAPER = PolicyConfig()
#: A narrow, shallow-sampling variant for CPU tests and smoke runs (same structure, ~0.1 M params).
TINY = PolicyConfig(
    sa1=(64, 0.05, 16),
    sa2=(16, 0.3, 16),
    sa1_mlp=(1, 16, 16, 16),
    sa2_mlp=(16, 32, 32, 64),
    sa3_mlp=(64, 64, 64, 128),
    fc=(256, 128, 128),
    groups=8,
    config_hidden=(32, 32),
    config_embedding=32,
    decoder_hidden=(128, 64),
)
#: Registered policy sizes, picked by name (``mpigen train --model``).
POLICY_CONFIGS: dict[str, PolicyConfig] = {"mpinets": PAPER, "tiny": TINY}


def policy_config(name: str) -> PolicyConfig:
    """The registered :class:`PolicyConfig` called ``name``; ValueError lists the valid names."""
    try:
        return POLICY_CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(POLICY_CONFIGS)}") from None


def _mlp(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (cin, cout) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(cin, cout))
        if i < len(widths) - 2:
            layers.append(nn.LeakyReLU())
    return nn.Sequential(*layers)


class PointCloudEncoder(nn.Module):
    """PointNet++ over (B, N, 4) clouds (xyz + label) -> (B, fc[-1]) embedding."""

    def __init__(self, config: PolicyConfig = PAPER):
        super().__init__()
        self.sa = nn.ModuleList(
            [
                SetAbstraction(list(config.sa1_mlp), *config.sa1),
                SetAbstraction(list(config.sa2_mlp), *config.sa2),
                SetAbstraction(list(config.sa3_mlp)),
            ]
        )
        layers: list[nn.Module] = []
        widths = [config.sa3_mlp[-1], *config.fc]
        for i, (cin, cout) in enumerate(zip(widths[:-1], widths[1:])):
            layers.append(nn.Linear(cin, cout))
            if i < len(widths) - 2:
                layers += [nn.GroupNorm(config.groups, cout), nn.LeakyReLU(inplace=True)]
        self.fc = nn.Sequential(*layers)

    def forward(self, point_cloud: torch.Tensor) -> torch.Tensor:
        xyz = point_cloud[..., :3].contiguous()
        features = point_cloud[..., 3:].transpose(1, 2).contiguous()
        for sa in self.sa:
            xyz, features = sa(xyz, features)
        return self.fc(features.squeeze(-1))


class MotionPolicyNetwork(nn.Module):
    """The MπNets policy: (point cloud, normalised configuration) -> normalised displacement.

    Args:
        config: network sizes; the default is the paper's architecture.
    """

    def __init__(self, config: PolicyConfig = PAPER):
        super().__init__()
        self.config = config
        self.point_cloud_encoder = PointCloudEncoder(config)
        self.config_encoder = _mlp([7, *config.config_hidden, config.config_embedding])
        # LeakyReLU after the config encoder's last layer is absent, as in the reference.
        self.decoder = _mlp([config.fc[-1] + config.config_embedding, *config.decoder_hidden, 7])

    def forward(self, point_cloud: torch.Tensor, configuration: torch.Tensor) -> torch.Tensor:
        """point_cloud (B, N, 4) [m + label], configuration (B, 7) in [-1, 1] -> (B, 7) displacement."""
        if point_cloud.ndim != 3 or point_cloud.shape[-1] != 4:
            raise ValueError(f"point_cloud must be (B, N, 4), got {tuple(point_cloud.shape)}")
        if configuration.ndim != 2 or configuration.shape[-1] != 7:
            raise ValueError(f"configuration must be (B, 7), got {tuple(configuration.shape)}")
        pc = self.point_cloud_encoder(point_cloud)
        cfg = self.config_encoder(configuration)
        return self.decoder(torch.cat([pc, cfg], dim=1))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
