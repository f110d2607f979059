"""The job config: YAML -> a typed, validated, frozen dataclass (JobConfig).

Every field has a default; the defaults are a small job, not the paper's 3.27 M (see configs/).
A malformed config raises JobConfigError naming the field as a dotted path, e.g.
`split.train: must be a number in [0, 1], got 'x'`.

The job's *content* fields (everything that decides which problems exist and what they contain)
are recorded in the dataset manifest (`JobConfig.to_dict(content_only=True)`); a `--resume` must
match them. Runtime fields (`ray.*`, `output`, `storage_options`) may differ between a run and its resume.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from datagen.exceptions import JobConfigError

EXPERT_CHOICES = ("global", "hybrid", "both")
SCENE_ORDERS = ("mix", "round_robin")
DEFAULT_OUTPUT = "data/demo"


def _fail(path: str, message: str) -> JobConfigError:
    return JobConfigError(f"job config field {path}: {message}")


#: Upper bounds of counts and seeds (docs/cluster.md, "Limits"): far above any real job (the paper's
#: dataset is 3.27 M problems), low enough that a typo is refused at once instead of planning for
#: hours while memory grows. Seeds must fit the index's int64 `seed` column.
MAX_PROBLEMS = 50_000_000
MAX_SCENES = 10_000_000
MAX_SEED = 2**63 - 1
MAX_CANDIDATES_PER_SET = 64
MAX_PAIRS = 4096
MAX_SCENES_PER_SHARD = 100_000
MAX_TIMEOUT_S = 86_400.0
MAX_RETRIES = 100
MAX_IN_FLIGHT = 100_000
MAX_CPUS = 100_000


def _int(path: str, v: Any, lo: int | None = None, allow_none: bool = False, hi: int | None = None) -> int | None:
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(path, f"must be an integer{' or null' if allow_none else ''}, got {v!r}")
    if lo is not None and v < lo:
        raise _fail(path, f"must be >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise _fail(path, f"must be <= {hi} (the documented limit), got {v!r}")
    return int(v)


def _float(path: str, v: Any, lo: float | None = None, hi: float | None = None, strict_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(path, f"must be a finite number, got {v!r}")
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise _fail(path, f"must be {'>' if strict_lo else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise _fail(path, f"must be <= {hi}, got {v!r}")
    return float(v)


def _mapping(path: str, v: Any) -> dict:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise _fail(path, f"must be a mapping, got {type(v).__name__} {v!r}")
    return dict(v)


@dataclass(frozen=True)
class SplitConfig:
    """Scene-level split fractions (each scene, with all its problems, lands in one split)."""

    # share of scenes in train / val / test; they sum to 1
    train: float = 0.9
    val: float = 0.05
    test: float = 0.05

    def __post_init__(self):
        for name in ("train", "val", "test"):
            object.__setattr__(self, name, _float(f"split.{name}", getattr(self, name), 0.0, 1.0))
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-6:
            raise _fail("split", f"train + val + test must be 1, got {total!r}")


@dataclass(frozen=True)
class SceneJobConfig:
    """What scenes and pairs a job draws (scenes/)."""

    # share per "scene_type/problem_type" (None: the paper's mix, scenes.config.ProblemMix())
    mix: Mapping[str, float] | None = None
    # "mix": each scene's type is drawn from `mix` by its rng; "round_robin": scene i takes the
    # (scene type, problem type) entry i mod len(mix entries) with a positive share (demo, tests)
    order: str = "mix"
    # candidates per start/target set (the paper: 7 -> 49 pairs a scene)
    candidates_per_set: int = 7
    # keep at most this many pairs a scene (None: all)
    max_pairs: int | None = None
    # per scene type: overrides of its scenes.config SceneConfig (key "ranges": "reference" | "paper")
    types: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    # overrides of scenes.config.CandidateConfig
    candidates: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.mix is not None:
            mix = _mapping("scenes.mix", self.mix)
            for k, v in mix.items():
                _float(f"scenes.mix.{k}", v, 0.0, 1.0)
            object.__setattr__(self, "mix", mix)
        if self.order not in SCENE_ORDERS:
            raise _fail("scenes.order", f"must be one of {', '.join(SCENE_ORDERS)}, got {self.order!r}")
        _int("scenes.candidates_per_set", self.candidates_per_set, 1, hi=MAX_CANDIDATES_PER_SET)
        _int("scenes.max_pairs", self.max_pairs, 1, allow_none=True, hi=MAX_PAIRS)
        object.__setattr__(self, "types", {k: _mapping(f"scenes.types.{k}", v)
                                           for k, v in _mapping("scenes.types", self.types).items()})
        object.__setattr__(self, "candidates", _mapping("scenes.candidates", self.candidates))
        # validate against the real scenes/ dataclasses (imports no planner)
        self.problem_mix()
        self.scene_configs()
        self.candidate_config()

    def problem_mix(self):
        from scenes.config import ProblemMix

        try:
            return ProblemMix() if self.mix is None else ProblemMix(dict(self.mix))
        except (ValueError, TypeError) as exc:
            raise _fail("scenes.mix", str(exc)) from None

    def mix_entries(self) -> list[tuple[str, str]]:
        """(scene_type, problem_type) entries with a positive share, in mix order."""
        return [(st, pt) for st, pt, s in self.problem_mix().weights if s > 0]

    def scene_configs(self) -> dict:
        from scenes.config import config_from_dict

        out = {}
        for name, values in self.types.items():
            try:
                out[name] = config_from_dict(name, dict(values))
            except (ValueError, TypeError) as exc:
                raise _fail(f"scenes.types.{name}", str(exc)) from None
        return out

    def candidate_config(self):
        from scenes.config import CandidateConfig

        return build_dataclass(CandidateConfig, self.candidates, "scenes.candidates")


@dataclass(frozen=True)
class RayConfig:
    """How the job runs on Ray (runtime only: not part of the dataset's identity)."""

    # most tasks in flight at once (None: 2 per solver actor: one running, one queued behind it)
    max_in_flight: int | None = None
    # whole scenes per Ray task when a task holds whole scenes (see pairs_per_task)
    scenes_per_task: int = 1
    # solver actors, each keeping one warm solver process (None: int(the cluster's CPUs at start /
    # cpus_per_task), at least 1; set it on an autoscaling cluster: pending actors scale it up)
    num_workers: int | None = None
    # pairs of one scene per task (None: from the job, datagen.sharding.pairs_per_task: whole scenes when
    # there are >= 4 tasks per actor, else scenes split so every actor stays busy to the end)
    pairs_per_task: int | None = None
    # retries of a task whose worker died (ray max_retries)
    max_retries: int = 3
    # start Ray's dashboard with an in-process local cluster (bound to 127.0.0.1): only when asked
    # (`mpigen generate --dashboard`, or true here); off, a local job runs on a lean local cluster
    # (lean_local). A cluster joined with --address has the dashboard its head was started with
    include_dashboard: bool = False
    # CPUs of an in-process cluster (None: all)
    num_cpus: int | None = None
    # CPUs one task reserves
    cpus_per_task: float = 1.0
    # split queued tasks as the queue drains (datagen.sharding.tail_pairs), so the solver actors
    # finish within about one pair of each other instead of idling behind the last long task
    split_tail: bool = True
    # with an in-process local cluster (no --address) of >= 2 workers: one of the workers is the
    # driver's own solver child (datagen.local_solver), spawned before Ray so it warms up and solves
    # while Ray and the solver actors start (the cores are half idle for seconds then); one actor
    # fewer is started. Off: every worker is a Ray solver actor
    local_solver: bool = True
    # an in-process local cluster without the dashboard starts only what a local job uses
    # (datagen.runtime.lean_local_ray): no autoscaler monitor, no log monitor (log_to_driver is off),
    # no workers prestarted beyond the actors', no metrics, task events or usage stats. Off (or with
    # the dashboard, which shows them): Ray's defaults
    lean_local: bool = True
    # with an in-process local cluster of >= 2 workers: one solver process warms up (imports, numba
    # caches, the experts' warm-up: ~1.4 CPU-s) and every solver process of the job, the local
    # solver's, the actors' and their replacements after a kill, is forked from it, warm
    # (datagen.zygote). Off: each spawns and warms its own
    solver_zygote: bool = True

    def __post_init__(self):
        _int("ray.max_in_flight", self.max_in_flight, 1, allow_none=True, hi=MAX_IN_FLIGHT)
        _int("ray.scenes_per_task", self.scenes_per_task, 1, hi=MAX_SCENES_PER_SHARD)
        _int("ray.num_workers", self.num_workers, 1, allow_none=True, hi=MAX_CPUS)
        _int("ray.pairs_per_task", self.pairs_per_task, 1, allow_none=True, hi=MAX_PAIRS)
        _int("ray.max_retries", self.max_retries, 0, hi=MAX_RETRIES)
        _int("ray.num_cpus", self.num_cpus, 1, allow_none=True, hi=MAX_CPUS)
        _float("ray.cpus_per_task", self.cpus_per_task, 0.0, hi=float(MAX_CPUS), strict_lo=True)
        for name in ("include_dashboard", "split_tail", "local_solver", "lean_local", "solver_zygote"):
            if not isinstance(getattr(self, name), bool):
                raise _fail(f"ray.{name}", f"must be true or false, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class JobConfig:
    """A generation job. See configs/*.yaml and docs/cluster.md.

    Attributes (YAML keys):
        num_problems: target number of attempted problems; the job plans
            ceil(num_problems / problems_per_scene) scenes (problems_per_scene = pairs a scene x 2
            directions x experts; a scene may yield fewer pairs). Ignored when num_scenes is set.
        num_scenes: number of scenes (overrides num_problems).
        experts: "global", "hybrid" or "both".
        seed: the job seed; every scene's rng is SeedSequence([seed, scene_index]).
        output: dataset directory or fsspec URL.
        storage_options: keyword arguments of the output's fsspec filesystem (runtime only), e.g.
            {"endpoint_url": "http://127.0.0.1:9000"} for an S3-compatible server; credentials are
            better left to the environment (AWS_ACCESS_KEY_ID, ..., AWS_ENDPOINT_URL).
        scenes_per_shard: scenes per shard (shards hold one split each).
        first_shard_scenes: scenes of the first shard of each split (at most scenes_per_shard), so
            the first commit comes after a scene's problems, not a whole shard's; 0: every shard
            scenes_per_shard (the layout of datasets begun before this field, which --resume keeps).
        problem_timeout_s: hard wall-clock limit per problem [s]; the two directions of a pair are
            solved together and get 2x; a cut problem is recorded as `timeout`.
        scene_timeout_s: hard limit for building one scene and its candidates [s].
        expert_configs: per expert name, overrides of its config dataclass (nested mappings for
            nested dataclasses), e.g. {"global": {"planner_budget_s": 2.0}}.
        scenes: SceneJobConfig. split: SplitConfig. ray: RayConfig.
        finger_width: opening of each finger [m] (0 to 0.04; default 0.025, the paper's) the experts
            plan and verify with; recorded per row (index column finger_width_m) and, when not the
            default, in the manifest's job config (a job without it reads as 0.025).
        debug_hang_problem_ids: TEST ONLY. Problems with these ids run a planner that never
            returns (a blocking C call), to test the hard timeout. Must stay empty in real jobs.
        debug_kill_scene_builds: TEST ONLY. Scenes whose first build in a task is SIGKILLed
            (the solver child, 50 ms after the request) and whose replacement child is SIGKILLed
            while starting, to test that nothing is lost. Must stay empty in real jobs.
    """

    num_problems: int | None = 32
    num_scenes: int | None = None
    experts: str = "both"
    seed: int = 0
    output: str = DEFAULT_OUTPUT
    storage_options: Mapping[str, Any] = field(default_factory=dict)
    scenes_per_shard: int = 16
    first_shard_scenes: int = 1
    problem_timeout_s: float = 60.0
    scene_timeout_s: float = 300.0
    expert_configs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    scenes: SceneJobConfig = field(default_factory=SceneJobConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    debug_hang_problem_ids: tuple[int, ...] = ()
    finger_width: float = 0.025
    debug_kill_scene_builds: tuple[int, ...] = ()

    def __post_init__(self):
        _int("num_problems", self.num_problems, 1, allow_none=True, hi=MAX_PROBLEMS)
        _int("num_scenes", self.num_scenes, 1, allow_none=True, hi=MAX_SCENES)
        if self.num_problems is None and self.num_scenes is None:
            raise _fail("num_problems", "set num_problems or num_scenes")
        if self.experts not in EXPERT_CHOICES:
            raise _fail("experts", f"must be one of {', '.join(EXPERT_CHOICES)}, got {self.experts!r}")
        _int("seed", self.seed, 0, hi=MAX_SEED)
        if not isinstance(self.output, str) or not self.output:
            raise _fail("output", f"must be a non-empty path or URL, got {self.output!r}")
        object.__setattr__(self, "storage_options", _mapping("storage_options", self.storage_options))
        _int("scenes_per_shard", self.scenes_per_shard, 1, hi=MAX_SCENES_PER_SHARD)
        _int("first_shard_scenes", self.first_shard_scenes, 0, hi=MAX_SCENES_PER_SHARD)
        _float("problem_timeout_s", self.problem_timeout_s, 0.0, MAX_TIMEOUT_S, strict_lo=True)
        _float("scene_timeout_s", self.scene_timeout_s, 0.0, MAX_TIMEOUT_S, strict_lo=True)
        object.__setattr__(self, "finger_width", _float("finger_width", self.finger_width, 0.0, 0.04))
        for name, typ in (("scenes", SceneJobConfig), ("split", SplitConfig), ("ray", RayConfig)):
            if not isinstance(getattr(self, name), typ):
                raise _fail(name, f"must be a mapping, got {getattr(self, name)!r}")
        ecs = _mapping("expert_configs", self.expert_configs)
        for name in ecs:
            if name not in ("global", "hybrid"):
                raise _fail(f"expert_configs.{name}", "unknown expert; valid: global, hybrid")
            ecs[name] = _mapping(f"expert_configs.{name}", ecs[name])
        object.__setattr__(self, "expert_configs", ecs)
        for name in self.expert_names:
            self.expert_config(name)  # validate now, in the driver (imports no planner)
        ids = self.debug_hang_problem_ids
        if not isinstance(ids, (list, tuple)) or any(isinstance(i, bool) or not isinstance(i, int) for i in ids):
            raise _fail("debug_hang_problem_ids", f"must be a list of integer problem ids, got {ids!r}")
        object.__setattr__(self, "debug_hang_problem_ids", tuple(int(i) for i in ids))
        ids = self.debug_kill_scene_builds
        if not isinstance(ids, (list, tuple)) or any(isinstance(i, bool) or not isinstance(i, int) for i in ids):
            raise _fail("debug_kill_scene_builds", f"must be a list of integer scene indices, got {ids!r}")
        object.__setattr__(self, "debug_kill_scene_builds", tuple(int(i) for i in ids))
        if self.total_scenes > MAX_SCENES:
            raise _fail("num_problems", f"plans {self.total_scenes} scenes, more than the limit {MAX_SCENES}; "
                                        f"split the job (e.g. by seed)")

    @property
    def expert_names(self) -> tuple[str, ...]:
        return ("global", "hybrid") if self.experts == "both" else (self.experts,)

    @property
    def pairs_per_scene(self) -> int:
        """Pairs a scene yields at most."""
        from scenes.generate import _set_size  # noqa: PLC2701 - the set-size rule lives there

        n = _set_size(self.scenes.candidates_per_set, self.scenes.max_pairs)
        return min(n * n, self.scenes.max_pairs or n * n)

    @property
    def problems_per_scene(self) -> int:
        return self.pairs_per_scene * 2 * len(self.expert_names)

    @property
    def total_scenes(self) -> int:
        if self.num_scenes is not None:
            return self.num_scenes
        return max(1, math.ceil(self.num_problems / self.problems_per_scene))

    def expert_config(self, name: str):
        """The expert's config dataclass with this job's overrides."""
        from experts.registry import config_class

        return build_dataclass(config_class(name), self.expert_configs.get(name, {}), f"expert_configs.{name}")

    def to_dict(self, content_only: bool = False) -> dict:
        """Plain JSON values (YAML keys). content_only drops runtime fields (ray, output)."""
        d = {
            "num_problems": self.num_problems, "num_scenes": self.num_scenes, "experts": self.experts,
            "seed": self.seed, "output": self.output, "scenes_per_shard": self.scenes_per_shard,
            "problem_timeout_s": self.problem_timeout_s, "scene_timeout_s": self.scene_timeout_s,
            "expert_configs": _jsonable(self.expert_configs), "scenes": _jsonable(dataclasses.asdict(self.scenes)),
            "split": dataclasses.asdict(self.split), "ray": dataclasses.asdict(self.ray),
            "debug_hang_problem_ids": list(self.debug_hang_problem_ids),
        }
        if self.first_shard_scenes:  # 0 (the older layout) is left out: manifests of earlier datasets match
            d["first_shard_scenes"] = self.first_shard_scenes
        if self.finger_width != 0.025:  # default jobs keep the manifests (and --resume) of older versions
            d["finger_width"] = self.finger_width
        if self.storage_options:  # only when set (a runtime field, like output)
            d["storage_options"] = _jsonable(self.storage_options)
        if self.debug_kill_scene_builds:  # only when set: manifests of earlier datasets stay resumable
            d["debug_kill_scene_builds"] = list(self.debug_kill_scene_builds)
        if content_only:
            for k in ("ray", "output", "storage_options"):
                d.pop(k, None)
            d["total_scenes"] = self.total_scenes
        return d

    def replace(self, **changes) -> JobConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, values: Mapping | None) -> JobConfig:
        """From parsed YAML/JSON (unknown keys raise, naming them)."""
        values = _mapping("(top level)", values)
        values.pop("total_scenes", None)  # written by to_dict(content_only=True)
        nested = {"scenes": SceneJobConfig, "split": SplitConfig, "ray": RayConfig}
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                v = values.pop(f.name)
                kwargs[f.name] = build_dataclass(nested[f.name], v, f.name) if f.name in nested else v
        if values:
            raise _fail(sorted(values)[0], f"unknown key; valid keys: {', '.join(f.name for f in dataclasses.fields(cls))}")
        return cls(**kwargs)


def _jsonable(v):
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def build_dataclass(cls: type, values: Any, path: str):
    """An instance of dataclass `cls` from a mapping, recursing into nested dataclass fields;
    lists become tuples. Errors name the dotted field path.

    Raises:
        JobConfigError: not a mapping, an unknown key, or the dataclass rejected a value.
    """
    values = _mapping(path, values)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise _fail(f"{path}.{unknown[0]}", f"unknown key; valid keys: {', '.join(sorted(fields))}")
    defaults = None
    kwargs = {}
    for name, v in values.items():
        f = fields[name]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if dataclasses.is_dataclass(default) and isinstance(v, Mapping):
            kwargs[name] = build_dataclass(type(default), v, f"{path}.{name}")
        elif isinstance(v, list):
            kwargs[name] = tuple(v)
        else:
            kwargs[name] = v
    try:
        return cls(**kwargs) if defaults is None else dataclasses.replace(defaults, **kwargs)
    except JobConfigError:
        raise
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        raise _fail(path, msg) from None


class _DuplicateKeyError(ValueError):
    pass


def _unique_key_loader():
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        """yaml.SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last)."""

        def construct_mapping(self, node, deep=False):
            seen: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node.start_mark.line + 1)
                except TypeError:  # an unhashable key: SafeLoader reports it
                    continue
                if first != key_node.start_mark.line + 1:
                    raise _DuplicateKeyError(f"key {key!r} is given twice (lines {first} and "
                                             f"{key_node.start_mark.line + 1})")
            return super().construct_mapping(node, deep=deep)

    return UniqueKeyLoader


def load_job_config(path: str | None, overrides: Mapping[str, Any] | None = None) -> JobConfig:
    """Read a YAML job config (None: all defaults) and apply top-level `overrides` (CLI flags).

    An empty file (or one of comments only) is refused: it is far more often a truncated or wrong
    file than a wish for defaults, which `{}` states explicitly. A key given twice in one mapping
    is refused too (plain YAML would keep the last silently).

    Raises:
        JobConfigError: unreadable or empty file, bad YAML, a duplicate key, or an invalid field.
    """
    import yaml

    _UniqueKeyLoader = _unique_key_loader()
    values: dict = {}
    if path is not None:
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as exc:
            raise JobConfigError(f"cannot read job config {path}: {exc.strerror}") from None
        if not text.strip() or all(not line.strip() or line.lstrip().startswith("#") for line in text.splitlines()):
            raise JobConfigError(f"job config {path} is empty; write `{{}}` for a job of all defaults, or "
                                 f"leave --config out for the demo job")
        try:
            loaded = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
        except _DuplicateKeyError as exc:
            raise JobConfigError(f"job config {path}: {exc}") from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1})" if mark is not None else ""
            raise JobConfigError(f"job config {path} is not valid YAML{where}") from None
        if loaded is not None and not isinstance(loaded, Mapping):
            raise JobConfigError(f"job config {path} must be a YAML mapping, got {type(loaded).__name__}")
        values = dict(loaded or {})
    for k, v in (overrides or {}).items():
        if v is not None:
            values[k] = v
    return JobConfig.from_mapping(values)


#: Problems a shard of a `--num-problems` job on the default (demo) config holds, about: a shard write
#: costs the driver ~0.1 s whatever its size, and the demo's 4 scenes a shard (16 problems) made a
#: 400-problem job write 28 shards (job_scenes_per_shard).
JOB_SHARD_PROBLEMS = 256


def job_scenes_per_shard(problems_per_scene: int, base: int) -> int:
    """Scenes a shard of a `--num-problems` job on the default config: about JOB_SHARD_PROBLEMS
    problems a shard, never fewer scenes than the config's `base` (the demo's 4). The first shard
    of each split keeps `first_shard_scenes` (1 scene: the first commit comes early). A pure
    function of the job, so the same command gives the same layout (and --resume keeps the
    dataset's own, datagen.driver._dataset_layout).

    Args:
        problems_per_scene: attempted problems a scene (pairs x 2 directions x experts), >= 1.
        base: the config's scenes_per_shard.
    """
    return int(min(MAX_SCENES_PER_SHARD, max(int(base), JOB_SHARD_PROBLEMS // max(1, int(problems_per_scene)))))


def demo_config() -> JobConfig:
    """The demo job of `mpigen generate` with no arguments (configs/demo.yaml holds the same):
    8 scenes, one per (scene type, problem type) of the paper's mix, one pair each, both experts,
    both directions -> 32 problems, written to data/demo."""
    return JobConfig(
        num_problems=None, num_scenes=8, experts="both", seed=0, output=DEFAULT_OUTPUT, scenes_per_shard=4,
        problem_timeout_s=60.0,
        scenes=SceneJobConfig(order="round_robin", candidates_per_set=1, max_pairs=1),
        split=SplitConfig(train=0.5, val=0.25, test=0.25),
    )
