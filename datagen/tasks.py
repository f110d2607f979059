"""The Ray task of a job: a pure function of (job config, scene indices) returning its results.

`solve_scenes` runs in a Ray worker. It never writes anything: it starts a solver child process
(datagen.solver), asks it for each scene and each (pair, expert), waits for every answer with a
deadline, and returns plain values (dicts, lists, numpy arrays) that the driver turns into shards.

Hard timeout: a (pair, expert) solve that exceeds 2 x problem_timeout_s (its two directions) is cut
by SIGKILLing the child; both directions are recorded with error code `timeout`, a fresh child is
started and the task goes on. A child that dies on its own records `worker_crash`. Neither depends
on the planner cooperating.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

import numpy as np

from datagen.exceptions import SolverProcessError
from datagen.protocol import FrameEOF, FrameTimeout, recv, send
from schemas.ids import DIRECTIONS, problem_id
from schemas.index import METRIC_COLUMNS

#: Arrays of the solver's scene answer that are not obstacle arrays.
_SCENE_EXTRAS = ("target_pose", "volume_centers", "volume_dims", "volume_quats", "goal_volume",
                 "negative_volumes")

#: Seconds a fresh solver process may take to import its libraries and answer `init`.
STARTUP_TIMEOUT_S = 300.0


class SolverProcess:
    """A solver child process with deadline-bounded requests.

    Args:
        config: the job config as a dict (JobConfig.to_dict()).
    """

    def __init__(self, config: dict):
        self.config = config
        self.proc: subprocess.Popen | None = None
        self.restarts = 0

    def start(self) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "datagen.solver", str(to_child_r), str(from_child_w)],
            pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL, close_fds=True)
        os.close(to_child_r)
        os.close(from_child_w)
        self._w, self._r = to_child_w, from_child_r
        try:
            self.request({"op": "init", "config": self.config}, STARTUP_TIMEOUT_S)
        except (FrameEOF, FrameTimeout):
            code = self.proc.poll()
            self.kill()
            raise SolverProcessError(
                f"the solver process did not start (exit status {code}); see the Ray worker log") from None

    def request(self, header: dict, timeout_s: float) -> tuple[dict, dict]:
        """Send one request and wait at most `timeout_s` for the answer.

        Raises:
            FrameTimeout: no answer in time (the caller kills the process).
            FrameEOF: the process died.
        """
        if self.proc is None:
            self.start()
        try:
            send(self._w, header)
        except (BrokenPipeError, OSError):
            raise FrameEOF() from None
        return recv(self._r, time.monotonic() + timeout_s)

    def kill(self) -> None:
        """SIGKILL the process (a hung planner cannot delay this) and reap it."""
        if self.proc is None:
            return
        try:
            self.proc.send_signal(signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        self.proc = None
        self.restarts += 1

    def close(self) -> None:
        if self.proc is None:
            return
        try:
            send(self._w, {"op": "exit"})
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self.kill()
        self.restarts -= 1

    def __enter__(self) -> SolverProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _failed_rows(config: dict, scene_index: int, pair_index: int, expert: str, code: str,
                 elapsed: float, scene: dict) -> list[dict]:
    return [_row(config, scene_index, pair_index, expert, d, scene,
                 {"accepted": False, "error_codes": [code], "plan_time_s": float("nan"),
                  "total_time_s": elapsed, "metrics": {}}) for d in DIRECTIONS]


def _row(config: dict, scene_index: int, pair_index: int, expert: str, direction: str, scene: dict,
         outcome: dict) -> dict:
    row = {
        "problem_id": problem_id(config["seed"], scene_index, pair_index, direction, expert),
        "scene_id": scene["scene_id"], "scene_index": scene_index, "pair_index": pair_index,
        "scene_type": scene["scene_type"], "problem_type": scene["problem_type"], "expert": expert,
        "direction": direction, "accepted": bool(outcome["accepted"]),
        "error_codes": list(outcome["error_codes"]), "seed": config["seed"],
        "plan_time_s": outcome["plan_time_s"], "total_time_s": outcome["total_time_s"],
        "finger_width_m": float(config.get("finger_width", 0.025)),
    }
    for k, v in outcome.get("metrics", {}).items():
        if k in METRIC_COLUMNS:
            row[k] = float(v) if v is not None else float("nan")
    return row


def _solve_one_scene(sp: SolverProcess, config: dict, scene_index: int, hang_ids: set[int]) -> dict:
    scene_timeout = float(config["scene_timeout_s"])
    pair_timeout = 2.0 * float(config["problem_timeout_s"])
    experts = ("global", "hybrid") if config["experts"] == "both" else (config["experts"],)
    result = {"scene_index": scene_index, "ok": False, "rows": [], "crashes": 0, "timeouts": 0}

    def build() -> tuple[dict, dict]:
        return sp.request({"op": "scene", "scene_index": scene_index}, scene_timeout)

    try:
        head, arrays = build()
    except FrameTimeout:
        sp.kill()
        result["reason"] = "scene_timeout"
        return result
    except FrameEOF:
        sp.kill()
        result["reason"] = "scene_crash"
        result["crashes"] += 1
        return result
    if not head["ok"]:
        result["reason"] = head["reason"]
        return result
    scene = {k: head[k] for k in ("scene_id", "scene_type", "problem_type", "num_cuboids", "num_cylinders")}
    result.update(scene)
    result["ok"] = True
    result["obstacles"] = {k: v for k, v in arrays.items() if k not in _SCENE_EXTRAS}
    targets = arrays["target_pose"]  # (P, 2, 7): forward target = goal, backward target = start
    # support volumes: the scene's table and, per (pair, direction), its goal's row and negatives
    nvol = int(head.get("num_volumes", 0))
    result["volumes"] = {k: arrays[k] if k in arrays else np.zeros((0, w), np.float64)
                         for k, w in (("volume_centers", 3), ("volume_dims", 3), ("volume_quats", 4))}
    result["num_volumes"] = nvol
    goal_vol = arrays.get("goal_volume", np.full((len(targets), 2), -1, np.int32))
    neg_vol = arrays.get("negative_volumes", np.zeros((len(targets), 2, nvol), bool))
    trajectories, target_poses, rows, goal_volumes, negative_volumes = [], [], [], [], []
    for k, pair_index in enumerate(head["pair_indices"]):
        for expert in experts:
            hang = any(problem_id(config["seed"], scene_index, pair_index, d, expert) in hang_ids
                       for d in DIRECTIONS)
            t0 = time.monotonic()
            try:
                if sp.proc is None:  # restarted after a kill: rebuild the (deterministic) scene
                    build()
                answer, trajs = sp.request({"op": "solve", "scene_index": scene_index, "pair_index": pair_index,
                                            "expert": expert, "hang": hang}, pair_timeout)
            except FrameTimeout:
                sp.kill()
                result["timeouts"] += 1
                rows.extend(_failed_rows(config, scene_index, pair_index, expert, "timeout",
                                         time.monotonic() - t0, scene))
                continue
            except FrameEOF:
                sp.kill()
                result["crashes"] += 1
                rows.extend(_failed_rows(config, scene_index, pair_index, expert, "worker_crash",
                                         time.monotonic() - t0, scene))
                continue
            for outcome in answer["outcomes"]:
                d = outcome["direction"]
                row = _row(config, scene_index, pair_index, expert, d, scene, outcome)
                if row["accepted"]:
                    row["traj"] = len(trajectories)
                    trajectories.append(trajs[d].astype(np.float32))
                    reached = outcome.get("target_pose")  # symmetric grasps: the twin the expert reached
                    target_poses.append((targets[k, DIRECTIONS.index(d)] if reached is None
                                         else np.asarray(reached)).astype(np.float32))
                    goal_volumes.append(int(goal_vol[k, DIRECTIONS.index(d)]))
                    negative_volumes.append(np.asarray(neg_vol[k, DIRECTIONS.index(d)], bool))
                rows.append(row)
    result["rows"] = rows
    result["trajectories"] = (np.stack(trajectories) if trajectories
                              else np.zeros((0, 50, 7), np.float32))
    result["target_poses"] = np.stack(target_poses) if target_poses else np.zeros((0, 7), np.float32)
    result["goal_volumes"] = np.array(goal_volumes, np.int32)
    result["negative_volumes"] = (np.stack(negative_volumes) if negative_volumes
                                  else np.zeros((0, nvol), bool))
    return result


def solve_scenes(config: dict, scene_indices: Sequence[int]) -> list[dict]:
    """Solve every (pair, expert) of the given scenes; returns one result dict per scene.

    Args:
        config: JobConfig.to_dict() of the job.
        scene_indices: scenes to solve.

    Returns:
        Per scene: {"scene_index", "ok", "reason" (if not ok), "scene_id", "scene_type",
        "problem_type", "obstacles" (padded float64 arrays), "volumes" (the scene's support
        volumes: "volume_centers" (V, 3), "volume_dims" (V, 3), "volume_quats" (V, 4)),
        "num_volumes" V, "rows" (index rows without split/shard/row/scene_row; accepted ones
        carry "traj", their position in "trajectories"), "trajectories" (k, 50, 7) float32,
        "target_poses" (k, 7) float32, "goal_volumes" (k,) int32 (row in "volumes", -1: none),
        "negative_volumes" (k, V) bool, "timeouts", "crashes"}.
    """
    hang_ids = set(int(i) for i in config.get("debug_hang_problem_ids", ()))
    out = []
    sp = SolverProcess(config)
    try:
        for si in scene_indices:
            out.append(_solve_one_scene(sp, config, int(si), hang_ids))
    finally:
        sp.close()
    return out

