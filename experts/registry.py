"""Experts by registered name, with typed configurations.

Every expert is a class built from one frozen config dataclass and offers

    solve(problem: scenes.problem.PlanningProblem, rng: numpy.random.Generator) -> ExpertOutcome
    solve_pair(pair: scenes.problem.ProblemPair, rng) -> (forward: ExpertOutcome, backward: ExpertOutcome)

Classes are resolved lazily from their module path, so importing this module imports neither OMPL
nor any expert. An expert config sets its planner budget through a ``with_budget(seconds)`` method
(or, without one, a ``planner_budget_s`` field); :func:`with_budget` applies either.
"""

from __future__ import annotations

import dataclasses
import importlib
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple

from experts.exceptions import ExpertConfigError, UnknownExpertError


class ExpertSpec(NamedTuple):
    """Where an expert lives: module path, class name, config class name (importable from the
    expert's module too) and the module defining the config (imported alone by config_class, so a
    job driver validating configs imports no expert, its kernels or numba)."""

    module: str
    class_name: str
    config_name: str
    config_module: str


#: name -> spec; read-only.
EXPERTS: Mapping[str, ExpertSpec] = MappingProxyType(
    {
        "global": ExpertSpec("experts.global_expert.expert", "GlobalExpert", "GlobalExpertConfig",
                             "experts.global_expert.config"),
        "hybrid": ExpertSpec("experts.hybrid.expert", "HybridExpert", "HybridExpertConfig", "experts.hybrid.config"),
    }
)


def expert_names() -> tuple[str, ...]:
    """The registered expert names."""
    return tuple(EXPERTS)


def _spec(name: str) -> ExpertSpec:
    try:
        return EXPERTS[name]
    except (KeyError, TypeError):
        raise UnknownExpertError(f"unknown expert {name!r}; valid experts: {', '.join(EXPERTS)}") from None


def expert_class(name: str) -> type:
    """The expert class registered as `name` (imports its module)."""
    spec = _spec(name)
    return getattr(importlib.import_module(spec.module), spec.class_name)


def config_class(name: str) -> type:
    """The config dataclass of the expert registered as `name`."""
    spec = _spec(name)
    return getattr(importlib.import_module(spec.config_module), spec.config_name)


def make_config(name: str, config: Any = None):
    """A config for expert `name` from None (defaults), an instance, or a mapping of field values.

    Raises:
        UnknownExpertError: unknown name (the message lists the valid ones).
        ExpertConfigError: a mapping with unknown fields, or a config of another expert's type.
    """
    cls = config_class(name)
    if config is None:
        return cls()
    if isinstance(config, cls):
        return config
    if isinstance(config, Mapping):
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - fields)
        if unknown:
            raise ExpertConfigError(
                f"unknown {name} expert config field(s) {', '.join(unknown)}; valid fields: {', '.join(sorted(fields))}"
            )
        return cls(**dict(config))
    raise ExpertConfigError(f"config for expert {name!r} must be None, a mapping or {cls.__name__}, got {type(config).__name__}")


def get_expert(name: str, config: Any = None):
    """An expert instance by registered name (``global`` or ``hybrid``); see :func:`make_config`."""
    return expert_class(name)(make_config(name, config))


def with_budget(config, budget_s: float):
    """A copy of an expert config with its planner budget set to `budget_s` [s].

    Uses ``config.with_budget(budget_s)`` when the config defines it; otherwise sets the field
    ``planner_budget_s`` (raising ``time_limit_s`` to fit).
    """
    if not (isinstance(budget_s, (int, float)) and budget_s > 0):
        raise ExpertConfigError(f"budget must be positive [s], got {budget_s!r}")
    if hasattr(config, "with_budget"):
        return config.with_budget(float(budget_s))
    if not hasattr(config, "planner_budget_s"):
        raise ExpertConfigError(f"{type(config).__name__} has no planner budget to set")
    changes: dict[str, float] = {"planner_budget_s": float(budget_s)}
    limit = getattr(config, "time_limit_s", None)
    if limit is not None and limit < budget_s:
        slack = limit - getattr(config, "planner_budget_s", 0.0)
        changes["time_limit_s"] = float(budget_s + max(slack, 1.0))
    return dataclasses.replace(config, **changes)
