"""launch/write_results.py's issue-11 HACL line: the evaluation's fall rate at the commands the
curriculum opened beyond its initial box (no compile: hand-made rows)."""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "launch"))
import write_results as wr  # noqa: E402

CFG = {"curriculum": {"kind": "hacl", "vx_init": [0.0, 1.5]}}
SWEEP = [dict(robot="go1", cmd_vx="1.5", fall_rate="0.5"),
         dict(robot="go1", cmd_vx="2.0", fall_rate="0.125"),
         dict(robot="a1", cmd_vx="2.0", fall_rate="0.0"),
         dict(robot="a1", cmd_vx="2.5", fall_rate="1.0")]


def _metrics(*vx_max_last):
    """Two logged iterations; the last one's rows (one per seed) carry ``vx_max_last``."""
    return ([dict(iteration="5", **{"curriculum/vx_max": "3.0"})]
            + [dict(iteration="10", **{"curriculum/vx_max": str(v)}) for v in vx_max_last])


def test_opened_commands_judged_by_their_worst_fall_rate():
    # seeds opened to 1.8 and 2.1: the larger counts; 2.0 m/s is inside, 1.5 (initial) and
    # 2.5 (never opened) are not; the 3.0 of an earlier iteration does not count
    line = wr.hacl_frontier(CFG, _metrics(1.8, 2.1), SWEEP)[0]
    assert "opened to 2.1 m/s" in line
    assert "worst fall rate 12% (go1 at 2 m/s): FAIL" in line
    ok = [dict(r, fall_rate="0.0") if r["cmd_vx"] == "2.0" else r for r in SWEEP]
    assert "worst fall rate 0%" in wr.hacl_frontier(CFG, _metrics(2.1), ok)[0]
    assert "PASS" in wr.hacl_frontier(CFG, _metrics(2.1), ok)[0]


def test_nothing_opened_is_said_to_hold_vacuously():
    line = wr.hacl_frontier(CFG, _metrics(1.5, 1.5), SWEEP)[0]
    assert "No bin beyond the initial box" in line and "vacuously" in line
    # not a HACL run: no line
    assert wr.hacl_frontier({"curriculum": {"kind": "grid"}}, _metrics(2.0), SWEEP) == []
