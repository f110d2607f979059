"""The solver child process: builds scenes and runs the experts for one Ray solver actor.

    python -m datagen.solver READ_FD WRITE_FD

A Ray solver actor (datagen.tasks.SolverActor) keeps one of these across its tasks
(datagen.tasks.SolverProcess) and sends it framed requests
(datagen.protocol); the task waits for each answer with a deadline and SIGKILLs this process when
the deadline passes. That is the hard per-problem timeout: it holds whatever the planner does,
even inside a C++ call that never returns, because the whole process dies. The process asks the
kernel to kill it if its parent (the Ray worker) dies (PR_SET_PDEATHSIG), so no orphan keeps
planning. It leaves through os._exit (OMPL 1.7.0 crashes in interpreter teardown).

Requests (header "op"):
  init   {"config": JobConfig dict}                    -> {"ok": true}
  warmup {}                                            -> {"ok": true} after importing the scene
                                                          builders and every expert of the job
                                                          (and their numba kernels)
  scene  {"scene_index": i}                            -> scene facts + the SceneRecord's arrays +
                                                          per (pair, direction) goal arrays, or ok false
  solve  {"scene_index": i, "pair_index": k, "expert": e, "hang": bool}
                                                       -> two outcomes (+ a TrajectoryRecord's
                                                          arrays per accepted direction) and the
                                                          solve's CPU seconds ("cpu_s"; scene
                                                          answers carry their build's too; and
                                                          "shared_cpu_s": the build CPU of the
                                                          candidates' checkers it reused)

Records travel as plain named arrays (schemas.records: `to_arrays` / `from_arrays`), never pickled.
  exit   {}
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import signal
import sys
import time

import numpy as np

from datagen.protocol import FrameEOF, recv, send


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask the kernel to send `sig` to this process when its parent dies (PR_SET_PDEATHSIG)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(sig))  # PR_SET_PDEATHSIG
    except OSError:
        pass


def hang_forever() -> None:
    """TEST ONLY (debug_hang_problem_ids): block inside a C call that never returns (pause(2))."""
    libc = ctypes.CDLL("libc.so.6")
    while True:
        libc.pause()


class SolverState:
    """What one solver process holds: the job config, experts, and the current scene (datagen.warmup
    runs one in the calling process)."""

    def __init__(self, config_dict: dict):
        from datagen.config import JobConfig

        self.config_dict = config_dict
        self.config = JobConfig.from_mapping(config_dict)
        self.warm_s: float | None = None  # the warm-up's seconds, once done (it runs once)
        self.experts = {}
        self.scene_index = None
        self.pairs = []
        self.checkers = None  # the built scene's SceneCheckers (its candidates'), handed to the experts
        self.handed: dict[str, float] = {}  # what the candidates built in it: name -> build CPU s
        self.credited: dict[str, set] = {}  # per expert, the handed names it reused (see _shared_cpu_s)
        self.goals: dict[str, np.ndarray] = {}  # the built scene's per (pair, direction) goal arrays
        self.outcomes = ()  # the last solve's experts.Outcome list (tests compare with it)

    def expert(self, name: str):
        if name not in self.experts:
            from experts.registry import get_expert

            self.experts[name] = get_expert(name, self.config.expert_config(name))
        return self.experts[name]

    def warmup(self) -> dict:
        """Import the scene builders and construct (and warm up) every expert of the job, so the
        first problem pays none of it. Once: a state forked warm (datagen.zygote) answers at once."""
        if self.warm_s is not None:
            return {"ok": True, "time_s": 0.0}
        import scenes.generate  # noqa: F401 - imported for its side effect: the import cost

        t0 = time.perf_counter()
        for name in self.config.expert_names:
            e = self.expert(name)
            if hasattr(e, "warmup"):
                e.warmup()
        self.warm_s = time.perf_counter() - t0
        return {"ok": True, "time_s": self.warm_s}

    def _problem_mix(self, scene_index: int):
        """The scenes.config.ProblemMix scene `scene_index` is drawn from (its mix entry under round_robin)."""
        from scenes.config import ProblemMix

        from datagen.sharding import scene_mix_entry

        cfg = self.config.scenes
        if cfg.order == "round_robin":
            return ProblemMix.only(*scene_mix_entry(cfg.mix_entries(), scene_index))
        return cfg.problem_mix()

    def build_scene(self, scene_index: int) -> tuple[dict, dict]:
        """Build scene `scene_index` and keep its pairs for `solve`.

        Returns:
            (header, arrays): header {"ok", "scene_type", "problem_type", "pair_indices",
            "num_pairs", "time_s"} (or {"ok": False, "reason", ...}); arrays: the scene's
            schemas.records.SceneRecord (`to_arrays()`) and, under GOAL_PREFIX, the per (pair,
            direction) goal arrays `target_pose` (P, 2, 7), `goal_volume` (P, 2) and
            `negative_volumes` (P, 2, V) (see `_goal_arrays`).
        """
        from scenes.exceptions import SceneRejected
        from scenes.generate import build_problems_with_checkers

        cfg = self.config.scenes
        self.scene_index, self.pairs, self.goals = None, [], {}
        self.release_checkers()
        t0, cpu0 = time.perf_counter(), time.process_time()
        try:
            scene, problem_type, pairs, self.checkers = build_problems_with_checkers(
                self.config.seed, scene_index, self._problem_mix(scene_index), cfg.scene_configs(),
                cfg.candidates_per_set, cfg.max_pairs, candidate_config=cfg.candidate_config(),
                finger_width=self.config.finger_width)
            self.handed, self.credited = dict(self.checkers.build_cpu_s), {}
        except SceneRejected as exc:
            return {"ok": False, "reason": f"scene_rejected:{exc.reason}",
                    "scene_type": getattr(exc, "scene_type", None), "time_s": time.perf_counter() - t0,
                    "cpu_s": time.process_time() - cpu0}, {}
        record, goals = _scene_record(self.config.seed, scene_index, scene, pairs)
        self.scene_index, self.pairs, self.goals = scene_index, pairs, goals
        header = {"ok": True, "scene_type": scene.scene_type, "problem_type": problem_type,
                  "num_pairs": len(pairs), "pair_indices": [p.pair_index for p in pairs],
                  "time_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
        return header, {**record.to_arrays(), **{GOAL_PREFIX + k: v for k, v in goals.items()}}

    def release_checkers(self) -> None:
        """Close the last scene's checkers (its mesh ensemble's pybullet bodies); safe to call twice."""
        if self.checkers is not None:
            self.checkers.close()
            self.checkers = None

    def _shared_cpu_s(self, expert: str, hits_before: dict[str, int]) -> float:
        """CPU seconds the candidates spent building the objects `expert` reused in its last solve
        (its `get` calls since `hits_before`), each counted once per (scene, expert): what the expert
        alone would have spent building them (bench/experts.py's "own" rate pays it; a lower bound:
        an object passed on without a `get` is not counted)."""
        if self.checkers is None:
            return 0.0
        hits = self.checkers.hits
        reused = {n for n in self.handed if hits.get(n, 0) > hits_before.get(n, 0)}
        new = reused - self.credited.setdefault(expert, set())
        self.credited[expert] |= new
        return float(sum(self.handed[n] for n in new))

    def _expert_for(self, name: str, pair):
        """The expert `name`, handed the scene's checkers (built for its candidates: the sphere
        model and mesh ensemble) through its `_scene(obstacles, finger_width, checks)` hook, so it
        builds only what the candidates did not."""
        e = self.expert(name)
        hook = getattr(e, "_scene", None)
        if hook is not None and self.checkers is not None and self.checkers.serves(pair.obstacles, pair.finger_width):
            hook(pair.obstacles, pair.finger_width, checks=self.checkers)
        return e

    def solve(self, scene_index: int, pair_index: int, expert: str, hang: bool) -> tuple[dict, dict]:
        """Run `expert` on one pair of the built scene (both directions).

        Returns:
            (header, arrays): header {"ok", "outcomes": [per direction {"direction", "accepted",
            "error_codes", "plan_time_s", "total_time_s", "metrics"}]}; arrays: per accepted
            direction d its schemas.records.TrajectoryRecord, `to_arrays(prefix=d + ".")`.
        """
        from schemas.ids import DIRECTIONS, problem_id
        from schemas.records import TrajectoryRecord

        from datagen.sharding import expert_rng

        if scene_index != self.scene_index:
            raise RuntimeError(f"Internal error: solve for scene {scene_index}, built {self.scene_index}")
        k, pair = next((k, p) for k, p in enumerate(self.pairs) if p.pair_index == pair_index)
        if hang:
            hang_forever()
        rng = expert_rng(self.config.seed, scene_index, pair_index, expert)
        if self.config.finger_width != pair.finger_width:
            pair = dataclasses.replace(pair, finger_width=self.config.finger_width)
        hits = dict(self.checkers.hits) if self.checkers is not None else {}
        cpu0 = time.process_time()
        self.outcomes = self._expert_for(expert, pair).solve_pair(pair, rng)
        header = {"ok": True, "outcomes": [], "cpu_s": time.process_time() - cpu0,
                  "shared_cpu_s": self._shared_cpu_s(expert, hits)}
        arrays = {}
        for o in self.outcomes:
            header["outcomes"].append({
                "direction": o.direction, "accepted": bool(o.accepted), "error_codes": list(o.error_codes),
                "plan_time_s": float(o.plan_time_s), "total_time_s": float(o.total_time_s),
                "metrics": {key: float(v) for key, v in o.metrics.items()}})
            if o.accepted:
                j = DIRECTIONS.index(o.direction)
                # the target the trajectory reached (symmetric grasps: T or T·Rz(π)); None: the requested one
                target = self.goals["target_pose"][k, j] if o.target_pose is None else o.target_pose
                record = TrajectoryRecord(
                    problem_id=problem_id(self.config.seed, scene_index, pair_index, o.direction, expert),
                    trajectories=np.asarray(o.trajectory, np.float64), target_pose=np.asarray(target, np.float64),
                    goal_volume=self.goals["goal_volume"][k, j], negative_volumes=self.goals["negative_volumes"][k, j])
                arrays.update(record.to_arrays(prefix=o.direction + "."))
        return header, arrays


#: Key prefix of the per (pair, direction) goal arrays in a scene answer.
GOAL_PREFIX = "goal."


def _goal_arrays(scene, pairs) -> dict[str, np.ndarray]:
    """Per (pair, direction) the requested target pose and the goal's support volumes.

    Returns:
        {"target_pose" (P, 2, 7) float64 (forward: pair.goal, backward: pair.start; DIRECTIONS
         order), "goal_volume" (P, 2) int32 (-1: none), "negative_volumes" (P, 2, V) bool},
        plus the scene's volume table under "volume_centers" / "volume_dims" / "volume_quats" (V, ·).
    """
    from robot.transforms import matrix_to_pose7
    from schemas.ids import DIRECTIONS
    from schemas.volumes import encode_goal_volumes

    targets = np.array([[matrix_to_pose7(p.goal.pose), matrix_to_pose7(p.start.pose)] for p in pairs])
    vols = encode_goal_volumes(scene.volumes, [p.problem(d).goal for p in pairs for d in DIRECTIONS])
    num_volumes = len(vols["volume_centers"])
    return {"target_pose": targets.reshape(len(pairs), 2, 7),
            "goal_volume": vols["goal_volume"].reshape(len(pairs), 2),
            "negative_volumes": vols["negative_volumes"].reshape(len(pairs), 2, num_volumes),
            **{k: vols[k] for k in ("volume_centers", "volume_dims", "volume_quats")}}


def _scene_record(seed: int, scene_index: int, scene, pairs):
    """The scene's schemas.records.SceneRecord and its pairs' goal arrays (see _goal_arrays)."""
    from schemas.ids import scene_id
    from schemas.records import SceneRecord

    obs = scene.obstacles
    goals = _goal_arrays(scene, pairs)
    record = SceneRecord(
        scene_id=scene_id(seed, scene_index), scene_index=scene_index, num_cuboids=obs.num_cuboids,
        num_cylinders=obs.num_cylinders, **obs.padded(max(1, obs.num_cuboids), max(1, obs.num_cylinders)),
        num_volumes=len(goals["volume_centers"]),
        **{k: goals.pop(k) for k in ("volume_centers", "volume_dims", "volume_quats")})
    return record, goals


def serve(read_fd: int, write_fd: int, state: SolverState | None = None) -> int:
    """Answer requests until `exit` or the pipe closes. `state`: a warm one (a child the zygote
    forked, datagen.zygote); an `init` with its config keeps it, another config replaces it."""
    while True:
        try:
            header, _ = recv(read_fd)
        except FrameEOF:
            return 0
        op = header.get("op")
        if op == "exit":
            return 0
        if op == "init":
            if state is None or state.config_dict != header["config"]:
                state = SolverState(header["config"])
            send(write_fd, {"ok": True, "pid": os.getpid()})
        elif op == "warmup":
            send(write_fd, state.warmup())
        elif op == "scene":
            send(write_fd, *state.build_scene(int(header["scene_index"])))
        elif op == "solve":
            send(write_fd, *state.solve(int(header["scene_index"]), int(header["pair_index"]),
                                        str(header["expert"]), bool(header.get("hang", False))))
        else:
            raise RuntimeError(f"Internal error: unknown solver op {op!r}")


def main(argv: list[str]) -> int:
    die_with_parent()
    read_fd, write_fd = int(argv[0]), int(argv[1])
    try:
        code = serve(read_fd, write_fd)
    except BaseException:  # noqa: BLE001 - report, then die without OMPL teardown
        import traceback

        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    main(sys.argv[1:])
