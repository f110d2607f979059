"""The motion certificate: the reach bound holds, thin walls are always caught, a near pass is accepted."""

from __future__ import annotations

import numpy as np
import pytest

from experts import result as rc
from experts.verify import VerifyConfig, verify, verify_report
from robot.collision.certify import SphereCertifier, motion_bound, reach_table, segment_lower_bound
from robot.collision.fcl_checker import link_meshes
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.kinematics import LINK_NAMES, eef_pose, fk
from robot.primitives import Cuboid, Obstacles
from robot.transforms import matrix_to_quat
from scenes.problem import Candidate, PlanningProblem

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
MESHES = {name: v for name, v, _ in link_meshes()}
ZERO_MARGIN = VerifyConfig(clearance_margin_m=0.0)


def _points_in_base(q: np.ndarray, link: str) -> np.ndarray:
    """Collision-mesh vertices of `link` in the base frame, (B, V, 3), for q (B, 7)."""
    t = fk(q)[:, LINK_NAMES.index(link)]
    return np.einsum("bij,vj->bvi", t[:, :3, :3], MESHES[link]) + t[:, None, :3, 3]


def test_reach_bounds_the_motion_of_every_mesh_vertex():
    rng = np.random.default_rng(0)
    table = reach_table()
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    qa = rng.uniform(lo, hi, size=(40, 7))
    qb = np.clip(qa + rng.uniform(-0.6, 0.6, size=(40, 7)), lo, hi)
    s = np.linspace(0.0, 1.0, 201)
    for name in MESHES:
        row = LINK_NAMES.index(name)
        bound = motion_bound(qa, qb, table.link[row][None])[:, 0]  # (40,)
        for i in range(len(qa)):
            path = _points_in_base(qa[i] + s[:, None] * (qb[i] - qa[i]), name)  # (201, V, 3)
            travelled = np.linalg.norm(np.diff(path, axis=0), axis=2).sum(axis=0).max()
            assert travelled <= bound[i] + 1e-9, (name, i, travelled, bound[i])
    # the base never moves; links further out reach further
    assert np.all(table.link[0] == 0) and table.link[LINK_NAMES.index("panda_hand"), 0] > table.link[1, 0]


def test_segment_lower_bound_is_the_cone_intersection():
    d = segment_lower_bound(np.array([0.03]), np.array([0.01]), np.array([0.02]))
    assert d[0] == pytest.approx(0.01)
    assert segment_lower_bound(np.array([0.01]), np.array([0.01]), np.array([0.04]))[0] == pytest.approx(-0.01)


def _problem(traj: np.ndarray, obstacles) -> PlanningProblem:
    goal = Candidate(config=traj[-1], pose=eef_pose(traj[-1:])[0])
    return PlanningProblem(start_config=traj[0], goal=goal, obstacles=Obstacles.from_primitives(list(obstacles)))


def _sweep(step_deg: float, centre: float, offset: float) -> np.ndarray:
    """Steps of joint 1 (step_deg each, ≤ 50 waypoints, ≤ 100° in all) such that `centre` lies at
    fraction `offset` of the middle segment."""
    step = np.radians(step_deg)
    n = min(50, int(100 / step_deg) + 1)
    theta = centre + (np.arange(n) - (n - 1) // 2 - offset) * step
    traj = np.repeat(Q0[None], n, axis=0)
    traj[:, 0] = theta
    return traj


def _wall_through(link: str, thickness: float) -> Cuboid:
    """A 2 cm × 2 cm wall of `thickness`, across the path of the link's mesh centroid at Q0 (joint 1)."""
    centroid = MESHES[link].mean(axis=0)
    t = fk(Q0)[LINK_NAMES.index(link)]
    p = t[:3, :3] @ centroid + t[:3, 3]
    tangent = np.cross([0.0, 0.0, 1.0], p)
    tangent /= np.linalg.norm(tangent)
    radial = np.array([p[0], p[1], 0.0]) / np.hypot(p[0], p[1])
    rot = np.stack([tangent, radial, [0.0, 0.0, 1.0]], axis=1)
    return Cuboid(center=p, dims=[thickness, 0.02, 0.02], quat=matrix_to_quat(rot))


@pytest.mark.parametrize("link", ["panda_rightfinger", "panda_link4", "panda_hand"])
@pytest.mark.parametrize("thickness", [0.004, 0.01])
@pytest.mark.parametrize("step_deg", [2.0, 5.0, 12.0])
def test_thin_wall_crossing_is_always_caught(link, thickness, step_deg):
    from robot.collision.ensemble import CollisionEnsemble

    wall = _wall_through(link, thickness)
    # the crossing falls between two waypoints (and between the old 3° samples)
    traj = _sweep(step_deg, Q0[0], 0.4)
    problem = _problem(traj, [wall])
    ens = CollisionEnsemble(problem.obstacles)
    assert not np.any(ens.env_collision(traj[[0, -1]]))
    assert rc.ENV_COLLISION in verify(traj, problem, config=ZERO_MARGIN, ensemble=ens)
    assert rc.ENV_COLLISION in verify(traj, problem, ensemble=ens)  # the default 2 mm margin too


def test_wall_missed_by_sampling_is_caught_by_the_certificate():
    """Two waypoints 12° apart (joint 1, arm stretched) and a 4 mm wall that the finger crosses between
    the old 3° samples (a fine scan of the ensemble confirms the crossing)."""
    from robot.collision.ensemble import CollisionEnsemble

    q = np.array([0.0, 1.2, 0.0, -0.1, 0.0, 1.5, 0.0])
    link = "panda_rightfinger"
    t = fk(q)[LINK_NAMES.index(link)]
    p = t[:3, :3] @ MESHES[link].mean(axis=0) + t[:3, 3]
    tangent = np.cross([0.0, 0.0, 1.0], p)
    tangent /= np.linalg.norm(tangent)
    radial = np.array([p[0], p[1], 0.0]) / np.hypot(p[0], p[1])
    rot = np.stack([tangent, radial, [0.0, 0.0, 1.0]], axis=1)
    wall = Cuboid(center=p, dims=[0.004, 0.004, 0.004], quat=matrix_to_quat(rot))
    ens = CollisionEnsemble(Obstacles.from_primitives([wall]))
    theta = np.radians(np.arange(-5.0, 5.0, 0.02))
    scan = np.repeat(q[None], len(theta), axis=0)
    scan[:, 0] += theta
    hit = np.degrees(theta[ens.env_collision(scan)])
    assert hit.size and hit.max() - hit.min() < 2.6  # the crossing lasts less than 3°
    traj = np.repeat(q[None], 50, axis=0)
    first = 0.5 * (hit.min() + hit.max()) - 1.5
    traj[:25, 0] = np.radians(first)
    traj[25:, 0] = np.radians(first + 12.0)
    problem = _problem(traj, [wall])
    assert not np.any(ens.env_collision(traj[[0, -1]]))
    sampled = verify(traj, problem, config=VerifyConfig(certify=False), ensemble=ens)
    assert rc.ENV_COLLISION not in sampled  # the old 3° sampling steps over the wall
    assert rc.ENV_COLLISION in verify(traj, problem, config=ZERO_MARGIN, ensemble=ens)


def _near_wall(gap: float) -> tuple[np.ndarray, Cuboid]:
    """A joint-1 sweep and a large wall whose face the robot's farthest hull vertex passes at `gap`."""
    traj = _sweep(1.0, 0.0, 0.5)
    # farthest distance of any moving hull vertex from the joint-1 axis (constant under joint 1)
    reach = max(np.hypot(*_points_in_base(Q0[None], n)[0, :, :2].T).max() for n in MESHES if n != "panda_link0")
    far = max(MESHES, key=lambda n: 0 if n == "panda_link0" else np.hypot(*_points_in_base(Q0[None], n)[0, :, :2].T).max())
    pts = _points_in_base(Q0[None], far)[0]
    v = pts[np.argmax(np.hypot(pts[:, 0], pts[:, 1]))]
    # sweep so that this vertex points along +x at the middle of the trajectory
    phi = np.arctan2(v[1], v[0])
    traj[:, 0] -= phi - Q0[0]
    wall = Cuboid(center=[reach + gap + 0.05, 0.0, v[2]], dims=[0.1, 2.0, 0.6])
    return traj, wall


def test_pass_one_millimetre_from_a_wall_is_accepted_with_margin_zero():
    traj, wall = _near_wall(0.001)
    problem = _problem(traj, [wall])
    report = verify_report(traj, problem, config=ZERO_MARGIN)
    assert report.codes == ()
    assert 0.0005 < report.min_clearance_m < 0.0015
    # at the default 2 mm margin the same motion is rejected with its own code, not as a collision
    assert verify(traj, problem) == (rc.LOW_CLEARANCE,)
    # 2 mm into the wall: a collision
    traj2, wall2 = _near_wall(-0.002)
    assert rc.ENV_COLLISION in verify(traj2, _problem(traj2, [wall2]), config=ZERO_MARGIN)


def test_sphere_certifier_rejects_a_crossing_and_accepts_free_space():
    from robot.collision.spheres import SphereChecker

    wall = _wall_through("panda_hand", 0.004)
    traj = _sweep(12.0, Q0[0], 0.4)
    cert = SphereCertifier(SphereChecker(Obstacles.from_primitives([wall])))
    mid = (len(traj) - 1) // 2
    assert not cert.polyline_free(traj[mid - 1:mid + 3])
    assert SphereCertifier(SphereChecker(Obstacles())).polyline_free(traj)
    far = SphereCertifier(SphereChecker(Obstacles.from_primitives([Cuboid(center=[0, 0, 3.0], dims=[0.1] * 3)])),
                          margin_m=0.01)
    assert far.polyline_free(traj)
