"""The clearance margin of verification at 0 and 5 mm (issue 10)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from experts import result as rc
from experts.verify import VerifyConfig, verify, verify_report


def _certify_tests():
    path = Path(__file__).resolve().parents[1] / "robot" / "test_certify.py"
    spec = importlib.util.spec_from_file_location("robot_test_certify", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_one_millimetre_from_a_wall_passes_at_zero_and_is_low_clearance_at_five():
    tc = _certify_tests()
    traj, wall = tc._near_wall(0.001)
    problem = tc._problem(traj, [wall])
    report = verify_report(traj, problem, config=VerifyConfig(clearance_margin_m=0.0))
    assert report.codes == ()
    assert 0.0005 < report.min_clearance_m < 0.0015
    assert verify(traj, problem, config=VerifyConfig(clearance_margin_m=0.005)) == (rc.LOW_CLEARANCE,)
    # 7 mm away the 5 mm margin is met
    traj7, wall7 = tc._near_wall(0.007)
    assert verify(traj7, tc._problem(traj7, [wall7]), config=VerifyConfig(clearance_margin_m=0.005)) == ()
