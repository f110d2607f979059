"""One registration per scene type: its config (and so its ranges), its generator, its target sampler.

Everything that needs a scene type's parts reads them from here: :mod:`scenes.config`
(``SCENE_TYPES``, ``config_class``), :func:`scenes.generate.generate_scene`,
:func:`scenes.candidates.sample_target_poses`, the CLI (`mpigen render scene --type`) and bench/.
Entries name their parts as ``"module:attribute"`` and resolve them on first use, so importing this
module imports none of the generators (and scenes.config can read the names without a cycle).

To add a scene type: write its config class (scenes/config.py), generator and target sampler, add
one :class:`SceneTypeSpec` below, and add the name to ``schemas.index.SCENE_TYPES`` (the dataset
format enumerates the values of its ``scene_type`` column; a test keeps the two equal).
"""

from __future__ import annotations

import importlib
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple

__all__ = ["SCENE_TYPE_SPECS", "SCENE_TYPE_NAMES", "SceneTypeSpec", "resolve"]


class SceneTypeSpec(NamedTuple):
    """Where a scene type's parts live, each as ``"module:attribute"``.

    Attributes:
        name: the registered name (the index's ``scene_type`` value).
        config: the frozen config dataclass (its fields hold the type's ranges).
        generator: ``(config, rng) -> Scene``.
        target_sampler: ``(scene, region, n, rng) -> poses (n, 4, 4)`` (task-oriented targets).
    """

    name: str
    config: str
    generator: str
    target_sampler: str


SCENE_TYPE_SPECS: Mapping[str, SceneTypeSpec] = MappingProxyType({s.name: s for s in (
    SceneTypeSpec("tabletop", "scenes.config:TabletopConfig", "scenes.tabletop:generate_tabletop",
                  "scenes.candidates:_tabletop_poses"),
    SceneTypeSpec("cubby", "scenes.config:CubbyConfig", "scenes.cubby:generate_cubby",
                  "scenes.candidates:_pocket_poses"),
    SceneTypeSpec("merged_cubby", "scenes.config:MergedCubbyConfig", "scenes.cubby:generate_merged_cubby",
                  "scenes.candidates:_pocket_poses"),
    SceneTypeSpec("dresser", "scenes.config:DresserConfig", "scenes.dresser:generate_dresser",
                  "scenes.candidates:_drawer_poses"),
)})

#: The registered scene type names, in registration order.
SCENE_TYPE_NAMES: tuple[str, ...] = tuple(SCENE_TYPE_SPECS)


def resolve(scene_type: str, part: str) -> Any:
    """The object registered as `part` ("config" | "generator" | "target_sampler") of `scene_type`.

    Raises:
        KeyError: `scene_type` is not registered (callers check names first, with a message that
            lists the valid ones: scenes.config.check_scene_type).
    """
    module, _, attr = getattr(SCENE_TYPE_SPECS[scene_type], part).partition(":")
    return getattr(importlib.import_module(module), attr)
