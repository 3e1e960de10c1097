"""The live tactile loop: determinism, reliability on lost contact, feedback vs open loop, CLI."""

from __future__ import annotations

import argparse
import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest

from tacdex.control.contact_controller import ContactStateController
from tacdex.control.contact_state import ContactEstimate, PlannedContact
from tacdex.control.execution import ExecutionConfig, execute
from tacdex.control.object_belief import ObjectBelief, ransac_lines, visible_edges
from tacdex.control.placements import Box, PlanarPose
from tacdex.control.primitives import pull_plan
from tacdex.control.setups import pull_setup
from tacdex.control.tactile_loop import TactileSensing
from tacdex.control.tasks import Task
from tacdex.errors import ConfigError
from tacdex.sim import Box as SimBox
from tacdex.sim import GelSlimModel, ImageOptions
from tacdex.sim.palm_world import PalmWorld, PalmWorldConfig, reduced_gelslim

BOX = Box()
BOX_SHAPE = SimBox(BOX.size_m)


def short_pull(goal_x: float = 0.016) -> Task:
    start = PlanarPose(0.0, 0.0, 0.0, 0)
    goal = PlanarPose(goal_x, 0.0, 0.0, 0)
    return Task("pull", BOX, start, goal, pull_plan(BOX, start, goal))


def execute_on(
    task: Task, config: ExecutionConfig, true_start=None, seed: int = 0, hook=None, true_box=None
):
    """Execute ``task`` on a world (seed ``seed``) whose box settled at ``true_start`` (a
    PlanarPose; default: the task's own start). ``true_box``: the world's box (a placements
    Box of the world's size, placed by its own height), when the task plans another."""
    start = task.start if true_start is None else true_start
    box = task.box if true_box is None else true_box
    with PalmWorld(PalmWorldConfig(seed=seed), X_WO=start.matrix(box)) as world:
        world.step(24)
        return execute(world, task, config, hook=hook)


def run_short(feedback: str, seed: int = 0, error=(0.0, 0.0, 0.0)):
    true_start = PlanarPose(error[0], error[1], error[2], 0)
    return execute_on(short_pull(), ExecutionConfig(feedback=feedback), true_start, seed)


def test_same_seed_same_run():
    a = run_short("tactile", seed=3, error=(0.002, -0.001, math.radians(2.0)))
    b = run_short("tactile", seed=3, error=(0.002, -0.001, math.radians(2.0)))
    assert a.ticks == b.ticks
    assert a.pos_err_m == b.pos_err_m and a.rot_err_rad == b.rot_err_rad
    assert a.pose_est_err_m == b.pose_est_err_m
    assert a.counts == b.counts


def test_tactile_beats_open_loop_on_a_perturbed_pull():
    err = (0.004, -0.002, math.radians(4.0))
    tactile = run_short("tactile", error=err)
    none = run_short("none", error=err)
    # open loop keeps the initial error (about 4.5 mm / 4 deg) and fails the success
    # test (3 mm and 2 deg); feedback passes it and removes most of the rotation error
    assert none.pos_err_m > 0.003 and none.rot_err_rad > math.radians(3.0)
    assert not none.success and tactile.success
    assert tactile.pos_err_m < none.pos_err_m
    assert tactile.rot_err_rad < 0.5 * none.rot_err_rad
    # the touch estimate beats the open-loop belief (the plan) about where the box is
    assert tactile.pose_est_err_m < none.pose_est_err_m


def test_palms_start_their_approach_where_the_located_box_puts_them():
    """A pivot on a box 4 mm and 4 deg off its nominal start: with the box located
    (``oracle``: the true pose), each palm is placed at its corrected stand-off and then
    moves only along its normal while it searches, never sideways across the box (a palm
    that swept onto its corrected start could brush the box on the way and read that as
    the touch)."""
    from tacdex.control.tasks import default_task

    task = default_task("pivot")
    s = task.start
    true_start = PlanarPose(s.x_m + 0.004, s.y_m - 0.002, s.yaw_rad + math.radians(4.0), s.face)
    poses: list[list[np.ndarray]] = []

    def hook(d: dict) -> None:
        if d["state"] == "approach":
            poses.append(d["X_WS"])

    execute_on(task, ExecutionConfig(feedback="oracle", max_frames=6), true_start, hook=hook)
    assert len(poses) >= 4
    for j in range(2):
        X0 = poses[0][j]
        for X in (p[j] for p in poses[1:4]):
            step = X[:3, 3] - X0[:3, 3]
            sideways = step - (step @ X0[:3, 2]) * X0[:3, 2]
            assert np.linalg.norm(sideways) < 2e-4  # m; the corrected start is ~4 mm away


def test_lost_contact_frame_holds_and_is_counted():
    cfg = reduced_gelslim(2)
    model = GelSlimModel(cfg, ImageOptions.noisy(), seed=0)
    far = np.eye(4)
    far[2, 3] = 0.05  # the box is 5 cm away from the gel: no contact in the image
    frame = model.render(BOX_SHAPE, far)
    sensing = TactileSensing("tactile", BOX.size_m, cfg.footprint_m, 1, 6000.0)
    sensing.init_belief(0, far)
    est = sensing.estimate(0, frame, 5e-4, update_belief=True)
    assert not est.valid and not est.in_contact
    # the frame without contact is counted once, as a lost frame, and nothing else
    assert dict(sensing.counts) == {"lost_frames": 1}
    assert sensing.estimate(0, None, 5e-4, update_belief=True).valid is False
    assert dict(sensing.counts) == {"lost_frames": 1, "sensor_error": 1}
    # a corrupted image (all black) must not raise either; it is counted exactly once,
    # as a lost frame (nothing seen) or as an estimator failure
    frame.rgb = np.zeros_like(frame.rgb)
    assert not sensing.estimate(0, frame, 5e-4, update_belief=True).valid
    black = {
        k: v - {"lost_frames": 1, "sensor_error": 1}.get(k, 0) for k, v in sensing.counts.items()
    }
    assert {k: v for k, v in black.items() if v} in ({"lost_frames": 1}, {"estimator_error": 1})
    ctrl = ContactStateController(pull_setup())
    cmd = ctrl.step([est], [PlannedContact()])
    assert cmd.status == "hold" and np.all(cmd.delta_normal_n == 0.0)
    assert ctrl.counts["hold"] == 1
    nan_est = ContactEstimate(math.nan, 0.0, 1, 3.0)
    assert ctrl.step([nan_est], [PlannedContact()]).status == "hold"


def box_on_gel(x: float, y: float, yaw: float) -> np.ndarray:
    """X_SO of the test box face-down on the gel, 0.6 mm pressed in, at (x, y) m, yaw rad."""
    X = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:3, 3] = [x, y, BOX.size_m[2] / 2 - 6e-4]
    return X


def test_belief_recovers_a_corner_from_the_imprint():
    cfg = reduced_gelslim(2)
    model = GelSlimModel(cfg, ImageOptions.noisy(), seed=1)
    from tacdex.control.tactile_loop import calibrate_edge_bias
    from tacdex.perception.estimator import OpenCVEstimator

    true = box_on_gel(-0.038, -0.066, math.radians(1.0))
    frame = model.render(BOX_SHAPE, true, normal_force_n=3.0)
    mask = OpenCVEstimator().estimate(frame).contact.mask
    assert len(ransac_lines(np.argwhere(mask)[:, ::-1] * cfg.m_per_px)) == 2
    from tacdex.control.object_belief import BeliefConfig

    belief = ObjectBelief(
        BOX.size_m,
        cfg.footprint_m,
        1,
        BeliefConfig(gain=1.0, edge_bias_m=calibrate_edge_bias(cfg, ImageOptions())),
    )
    prior = box_on_gel(-0.035, -0.069, math.radians(-3.0))
    belief.init(0, prior)
    assert len(visible_edges(BOX.size_m, belief.X_SO[0], cfg.footprint_m)) == 2
    for _ in range(3):
        assert belief.update(0, mask, cfg.m_per_px) >= 2
    X = belief.X_SO[0]
    # the corner seen in a noisy image removes most of a 4.2 mm / 4 deg prior error
    prior_err = np.linalg.norm(prior[:2, 3] - true[:2, 3])
    assert np.linalg.norm(X[:2, 3] - true[:2, 3]) < 0.5 * prior_err
    yaw = math.atan2(X[1, 0], X[0, 0])
    assert abs(yaw - math.radians(1.0)) < 0.5 * math.radians(4.0)


def test_settled_belief_rejects_an_edge_fit_that_turns_it_too_far():
    """A fresh belief takes a fit that turns it 6 deg (a prior yaw error); a settled one
    (``settled_edges`` reached) refuses it as an outlier, counts it and stays put."""
    from tacdex.control.object_belief import BeliefConfig
    from tacdex.perception.estimator import OpenCVEstimator

    cfg = reduced_gelslim(2)
    model = GelSlimModel(cfg, ImageOptions(), seed=1)

    def pose(yaw: float) -> np.ndarray:
        return box_on_gel(-0.038, -0.066, yaw)

    frame = model.render(BOX_SHAPE, pose(math.radians(1.0)), normal_force_n=3.0)
    mask = OpenCVEstimator().estimate(frame).contact.mask
    prior = pose(math.radians(-5.0))

    def belief(settled_edges: int) -> ObjectBelief:
        b = ObjectBelief(
            BOX.size_m, cfg.footprint_m, 1, BeliefConfig(gain=1.0, settled_edges=settled_edges)
        )
        b.init(0, prior)
        return b

    fresh = belief(settled_edges=20)
    assert fresh.update(0, mask, cfg.m_per_px) >= 1
    yaw = math.atan2(fresh.X_SO[0][1, 0], fresh.X_SO[0][0, 0])
    assert abs(yaw - math.radians(1.0)) < math.radians(1.5)  # turned by the fit's ~6 deg
    settled = belief(settled_edges=0)
    assert settled.update(0, mask, cfg.m_per_px) == 0
    assert settled.rejected[0] >= 1
    np.testing.assert_array_equal(settled.X_SO[0], prior)
    with pytest.raises(ConfigError, match="settled_angle_rad"):
        BeliefConfig(settled_angle_rad=math.radians(20.0))


def test_one_edge_corrects_yaw_and_offset_and_leaves_the_position_along_it():
    """A single straight edge across the view observes the box's turn and its distance
    from the sensor centre, not where the box lies along the edge: the belief takes the
    first two from the imprint and keeps its own value of the third, instead of moving it
    by the turn times the 72 mm from the seen edge to the box's centre."""
    from tacdex.control.object_belief import BeliefConfig
    from tacdex.control.tactile_loop import calibrate_edge_bias
    from tacdex.perception.estimator import OpenCVEstimator

    cfg = reduced_gelslim(2)
    model = GelSlimModel(cfg, ImageOptions(), seed=1)

    half_y = BOX.size_m[1] / 2
    true = box_on_gel(0.001, -half_y - 0.004, math.radians(1.5))
    frame = model.render(BOX_SHAPE, true, normal_force_n=3.0)
    mask = OpenCVEstimator().estimate(frame).contact.mask
    prior = box_on_gel(0.003, -half_y - 0.006, math.radians(-1.5))
    belief = ObjectBelief(
        BOX.size_m,
        cfg.footprint_m,
        1,
        BeliefConfig(gain=1.0, edge_bias_m=calibrate_edge_bias(cfg, ImageOptions())),
    )
    belief.init(0, prior)
    assert len(visible_edges(BOX.size_m, prior, cfg.footprint_m)) == 1
    for _ in range(3):
        assert belief.update(0, mask, cfg.m_per_px) >= 1  # one edge, once per pass
    X = belief.X_SO[0]
    yaw = math.atan2(X[1, 0], X[0, 0])
    assert abs(yaw - math.radians(1.5)) < math.radians(0.5)  # from a 3 deg error
    t = np.array([math.cos(math.radians(1.5)), math.sin(math.radians(1.5))])  # along the edge
    n = np.array([-t[1], t[0]])
    # distance from the edge: measured, from 2 mm off to within the skirt calibration's
    # residual at this press (0.4-0.5 mm)
    assert abs((X[:2, 3] - true[:2, 3]) @ n) < 6e-4
    # along the edge: unobserved, kept (the old turn about the seen edge moved it 3.5 mm)
    assert abs((X[:2, 3] - prior[:2, 3]) @ t) < 2e-4


@pytest.mark.slow
def test_run_cli_json_fields_default_pull():
    from tacdex.control.run_cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["run", "--primitive", "pull", "--feedback", "oracle", "--json"])
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert args.func(args) == 0
    out = json.loads(buf.getvalue().strip().splitlines()[-1])
    for key in (
        "success",
        "pos_err_mm",
        "rot_err_deg",
        "pose_est_err_mm",
        "pose_est_err_deg",
        "slip_events",
        "loop_hz",
    ):
        assert key in out
    assert out["success"] is True and out["pos_err_mm"] < 3.0


def _cli(argv: list[str]) -> dict:
    from tacdex.control.run_cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert args.func(args) == 0
    return json.loads(buf.getvalue().strip().splitlines()[-1])


def test_cli_json_fields_on_a_short_task(monkeypatch, tmp_path):
    import tacdex.control.trials as trials

    monkeypatch.setattr(trials, "default_task", lambda primitive: short_pull(0.008))
    rrd = tmp_path / "run.rrd"
    out = _cli(
        [
            "run",
            "--primitive",
            "pull",
            "--feedback",
            "oracle",
            "--seed",
            "1",
            "--rrd",
            str(rrd),
            "--json",
        ]
    )
    for key in (
        "success",
        "pos_err_mm",
        "rot_err_deg",
        "pose_est_err_mm",
        "pose_est_err_deg",
        "slip_events",
        "loop_hz",
    ):
        assert key in out
    assert out["pose_est_err_mm"] == 0.0  # oracle: the estimate is the truth
    from tacdex.viz.rerun_log import recording_rows

    rows = recording_rows(rrd)
    assert any(k.startswith("/world/box") for k in rows)
    assert any(k.startswith("/palm0/rgb") for k in rows)
    assert any(k.startswith("/signals") for k in rows)
    assert "/palm0/rgb/est_line" in rows and "/palm0/rgb/true_edge" in rows
    summary = _cli(
        ["trial", "--primitive", "pull", "--n", "1", "--feedback", "none", "--seed", "2", "--json"]
    )
    assert summary["n"] == 1 and summary["success_rate"] in (0.0, 1.0)
    for key in ("pos_err_mm", "rot_err_deg"):
        assert set(summary[key]) == {"median", "p95"}
    for key in ("pose_est_err_mm", "pose_est_err_deg", "loop_hz", "real_time_factor"):
        assert "median" in summary[key]
    # ticks of the 240 Hz physics per wall second = 240 x (simulated / wall seconds)
    assert summary["loop_hz"]["median"] == pytest.approx(
        240.0 * summary["real_time_factor"]["median"], rel=1e-3
    )


def test_trials_in_worker_processes_match_one_process():
    """Trial i draws from its own seed: two worker processes give the same per-trial
    results, in the same order, as one process; a bad worker count is refused."""
    from tacdex.control.trials import TrialConfig, run_trials

    cfg = TrialConfig(primitive="pull", n=2, feedback="none", seed=2)
    seen: list[int] = []
    one, r1 = run_trials(cfg)
    two, r2 = run_trials(cfg, lambda i, r: seen.append(i), workers=2)
    assert seen == [0, 1]
    assert [(r.pos_err_m, r.rot_err_rad, r.ticks) for r in r1] == [
        (r.pos_err_m, r.rot_err_rad, r.ticks) for r in r2
    ]
    assert one["pos_err_mm"] == two["pos_err_mm"] and one["success_rate"] == two["success_rate"]
    with pytest.raises(ConfigError, match="workers"):
        run_trials(cfg, workers=0)


def test_unseen_contact_holds_a_pivot_and_aborts_a_pull(monkeypatch):
    """Frames that show no contact while the palms hold the box: past ``max_lost_frames``
    a pull aborts (counted once), while a pivot (whose palms' gels a box face can cover
    whole, which shows no contact) holds its correction on those frames and goes on to
    the preview's end."""
    from tacdex.control.tasks import default_task

    seen = TactileSensing.estimate

    def blind(self, palm, frame, press_m, update_belief):  # nothing seen while holding
        est = seen(self, palm, frame, press_m, update_belief)
        return ContactEstimate.lost() if update_belief else est

    monkeypatch.setattr(TactileSensing, "estimate", blind)
    config = ExecutionConfig(feedback="tactile", localise=False, max_lost_frames=10, max_frames=130)
    pull, pivot = (execute_on(default_task(p), config) for p in ("pull", "pivot"))
    assert pull.aborted and pull.counts["abort_lost_contact"] == 1
    assert not pivot.aborted and "abort_lost_contact" not in pivot.counts
    assert pivot.counts["hold"] > 10  # every blind frame held the correction
    assert pivot.counts["stopped_early"] == 1  # it ran on to the preview's end


def test_a_palm_that_starts_in_contact_backs_off_until_its_gel_clears():
    """A box taller than planned meets the palm at its stand-off: its gel shows contact from
    the first frame. A touch only counts after a clear frame (so an old imprint is never
    taken for a new touch), and the palm used to wait for one, for ever (pivot trial 88's
    probe timed out after 5000 frames). It now backs off until its gel clears and then
    touches the box."""
    tall = PalmWorldConfig().box_size_m
    short = Box((tall[0], tall[1], tall[2] - 0.012), BOX.mass_kg)  # the plan's box: 12 mm lower
    start = PlanarPose(0.0, 0.0, 0.0, 0)
    goal = PlanarPose(0.016, 0.0, 0.0, 0)
    task = Task("pull", short, start, goal, pull_plan(short, start, goal))
    states: list[str] = []
    config = ExecutionConfig(feedback="tactile", max_frames=240)
    r = execute_on(
        task, config, hook=lambda d: states.append(d["state"]), true_box=Box(tall, BOX.mass_kg)
    )
    assert r.counts["approach_backoff_frames"] > 0
    assert not r.aborted and "abort_timeout" not in r.counts
    assert "press" in states and "execute" in states  # it touched, pressed and pulled


def test_ransac_draws_what_a_fresh_seeded_generator_draws():
    # the cached generator is reset to its seed's start state on every call, so each call
    # samples as np.random.default_rng(seed) would, whatever ran before
    from tacdex.control.object_belief import _seeded

    for seed in (0, 1, 12345):
        for _ in range(3):
            want = np.random.default_rng(seed).integers(0, 500, (120, 2))
            assert np.array_equal(_seeded(seed).integers(0, 500, (120, 2)), want)
    pts = np.random.default_rng(3).random((400, 2)) * 0.01
    pts[:200, 1] = 0.002  # one straight edge ...
    pts[200:, 1] = 0.004 + 0.006 * pts[200:, 1] / 0.01  # ... clear of scattered points
    first = ransac_lines(pts, n_lines=1)
    _seeded(0).random(1000)  # the shared generator moved on ...
    again = ransac_lines(pts, n_lines=1)  # ... and the same call gives the same line
    assert len(first) == 1 and np.array_equal(first[0][0], again[0][0])
    assert abs(first[0][0][1] - 0.002) < 1e-9 and abs(first[0][1][1]) < 1e-9
