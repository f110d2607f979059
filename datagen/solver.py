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
  scene  {"scene_index": i}                            -> scene facts + obstacle arrays + target
                                                          poses + support volumes, or ok false
  solve  {"scene_index": i, "pair_index": k, "expert": e, "hang": bool}
                                                       -> two outcomes (+ accepted trajectories)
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


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def hang_forever() -> None:
    """TEST ONLY (debug_hang_problem_ids): block inside a C call that never returns (pause(2))."""
    libc = ctypes.CDLL("libc.so.6")
    while True:
        libc.pause()


class _State:
    """What one solver process holds: the job config, experts, and the current scene."""

    def __init__(self, config_dict: dict):
        from datagen.config import JobConfig

        self.config = JobConfig.from_mapping(config_dict)
        self.experts = {}
        self.scene_index = None
        self.pairs = []

    def expert(self, name: str):
        if name not in self.experts:
            from experts.registry import get_expert

            self.experts[name] = get_expert(name, self.config.expert_config(name))
        return self.experts[name]

    def warmup(self) -> dict:
        """Import the scene builders and construct (and warm up) every expert of the job, so the
        first problem pays none of it."""
        import scenes.generate  # noqa: F401 - imported for its side effect: the import cost

        t0 = time.perf_counter()
        for name in self.config.expert_names:
            e = self.expert(name)
            if hasattr(e, "warmup"):
                e.warmup()
        return {"ok": True, "time_s": time.perf_counter() - t0}

    def build_scene(self, scene_index: int) -> tuple[dict, dict]:
        from robot.transforms import matrix_to_pose7
        from scenes.config import ProblemMix
        from scenes.exceptions import SceneRejected
        from schemas.ids import DIRECTIONS, scene_id

        from datagen.plan import scene_mix_entry
        from datagen.volumes import encode_goal_volumes

        cfg = self.config.scenes
        if cfg.order == "round_robin":
            st, pt = scene_mix_entry(cfg.mix_entries(), scene_index)
            mix = ProblemMix.only(st, pt)
        else:
            mix = cfg.problem_mix()
        from scenes.generate import build_problems

        self.scene_index, self.pairs = None, []
        t0 = time.perf_counter()
        try:
            scene, problem_type, pairs = build_problems(
                self.config.seed, scene_index, mix, cfg.scene_configs(), cfg.candidates_per_set,
                cfg.max_pairs, candidate_config=cfg.candidate_config(), finger_width=self.config.finger_width)
        except SceneRejected as exc:
            return {"ok": False, "reason": f"scene_rejected:{exc.reason}",
                    "scene_type": getattr(exc, "scene_type", None), "time_s": time.perf_counter() - t0}, {}
        self.scene_index, self.pairs = scene_index, pairs
        obs = scene.obstacles
        arrays = obs.padded(max(1, obs.num_cuboids), max(1, obs.num_cylinders))
        targets = np.array([[matrix_to_pose7(p.goal.pose), matrix_to_pose7(p.start.pose)] for p in pairs])
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        arrays["target_pose"] = targets.reshape(len(pairs), 2, 7)
        # the goal of each direction: forward -> pair.goal, backward -> pair.start (DIRECTIONS order)
        vols = encode_goal_volumes(scene.volumes, [p.problem(d).goal for p in pairs for d in DIRECTIONS])
        num_volumes = len(vols["volume_centers"])
        for name in ("volume_centers", "volume_dims", "volume_quats"):
            arrays[name] = vols[name]
        arrays["goal_volume"] = vols["goal_volume"].reshape(len(pairs), 2)
        arrays["negative_volumes"] = vols["negative_volumes"].reshape(len(pairs), 2, num_volumes)
        header = {"ok": True, "scene_type": scene.scene_type, "problem_type": problem_type,
                  "scene_id": scene_id(self.config.seed, scene_index), "num_pairs": len(pairs),
                  "pair_indices": [p.pair_index for p in pairs], "num_cuboids": obs.num_cuboids,
                  "num_cylinders": obs.num_cylinders, "num_volumes": num_volumes,
                  "time_s": time.perf_counter() - t0}
        return header, arrays

    def solve(self, scene_index: int, pair_index: int, expert: str, hang: bool) -> tuple[dict, dict]:
        from datagen.plan import expert_rng

        if scene_index != self.scene_index:
            raise RuntimeError(f"Internal error: solve for scene {scene_index}, built {self.scene_index}")
        pair = next(p for p in self.pairs if p.pair_index == pair_index)
        if hang:
            hang_forever()
        rng = expert_rng(self.config.seed, scene_index, pair_index, expert)
        if self.config.finger_width != pair.finger_width:
            pair = dataclasses.replace(pair, finger_width=self.config.finger_width)
        outcomes = self.expert(expert).solve_pair(pair, rng)
        header = {"ok": True, "outcomes": []}
        arrays = {}
        for o in outcomes:
            header["outcomes"].append({
                "direction": o.direction, "accepted": bool(o.accepted), "error_codes": list(o.error_codes),
                "plan_time_s": float(o.plan_time_s), "total_time_s": float(o.total_time_s),
                "metrics": {k: float(v) for k, v in o.metrics.items()},
                # the target the trajectory reached (symmetric grasps: T or T·Rz(π)); None: the requested one
                "target_pose": None if o.target_pose is None else [float(v) for v in o.target_pose],
            })
            if o.accepted:
                arrays[o.direction] = np.asarray(o.trajectory, dtype=np.float64)
        return header, arrays


def serve(read_fd: int, write_fd: int) -> int:
    state = None
    while True:
        try:
            header, _ = recv(read_fd)
        except FrameEOF:
            return 0
        op = header.get("op")
        if op == "exit":
            return 0
        if op == "init":
            state = _State(header["config"])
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
    _die_with_parent()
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
