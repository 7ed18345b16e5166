"""
The camera measurement model and the ``source: relative`` input, without ROS (Sec. 3.7.3).

* the seeded stream: the same seed gives the same frames; every step draws
  the same five numbers whatever is visible, so step ``k``'s noise depends
  only on ``(seed, k)``;
* the delays are drawn in ``[delay_min, delay_max]`` and rounded up to
  ``N * Ts`` (rule 1); frames keep their capture stamp (rule 4);
* boundary pairs just inside / just outside the field of view and the range
  limits;
* the noise and dropout statistics match their parameters;
* the follower fed with frames sees exactly the camera's ``(rho, alpha,
  phi)``; rule 2 on capture stamps; the speed estimator is exact on an arc;
  losing the target stops the robot with the reason, and it resumes;
* parameter refusals name the value and the bound.
"""
import math

from merlin_formation import params as P
from merlin_formation.camera import Camera, CameraConfig, Frame, polar_covariance, visibility
from merlin_formation.control import Follower
from merlin_formation.model import formation_outputs, State, step
from merlin_formation.relative import (relative_outputs, RelativeConfig, RelativeTracker,
                                       TARGET_LOST)
import numpy as np
import pytest

TS = 0.1
EPS = 1e-9


def cam(**kw):
    return Camera(CameraConfig(**kw))


def pose_at(rho, alpha, phi_rel=0.0):
    """Place a follower at the origin, heading 0, and a target at ``(rho, alpha)``, ``phi_rel``."""
    return (State(0.0, rho * math.cos(alpha), rho * math.sin(alpha), phi_rel),
            State(0.0, 0.0, 0.0, 0.0))


def test_the_same_seed_gives_the_same_frames_and_another_seed_does_not():
    a, b, c = (cam(noise_rho=0.02, noise_alpha=0.02, noise_yaw=0.03, dropout=0.2, seed=s)
               for s in (7, 7, 8))
    target, own = pose_at(1.5, 0.1)
    fa = [a.capture(k * TS, target, own) for k in range(200)]
    fb = [b.capture(k * TS, target, own) for k in range(200)]
    fc = [c.capture(k * TS, target, own) for k in range(200)]
    assert fa == fb
    assert fa != fc


def test_every_step_draws_five_numbers_whatever_is_visible():
    seen, hidden = cam(noise_rho=0.05, seed=3), cam(noise_rho=0.05, seed=3)
    target, own = pose_at(1.5, 0.0)
    far, _ = pose_at(50.0, 0.0)                       # out of range
    aside, _ = pose_at(1.5, 1.5)                      # out of the field of view
    for k in range(10):
        seen.capture(k * TS, target, own)
        hidden.capture(k * TS, far if k % 2 else aside, own)
    assert hidden.counts['out_of_range'] == 5 and hidden.counts['out_of_fov'] == 5
    assert seen.rng.getstate() == hidden.rng.getstate()
    assert seen.capture(1.0, target, own) == hidden.capture(1.0, target, own)


def test_delays_are_drawn_in_the_bounds_and_rounded_up_to_whole_periods():
    c = cam(delay_min=0.4, delay_max=0.6, seed=1)
    target, own = pose_at(1.5, 0.0)
    delays = [c.capture(k * TS, target, own).delay for k in range(500)]
    n = np.round(np.array(delays) / TS, 9)
    assert np.all(n == np.round(n)), 'a delay is not a whole number of periods (rule 1)'
    assert set(np.round(delays, 9)) <= {0.4, 0.5, 0.6}
    assert {0.5, 0.6} <= set(np.round(delays, 9))


def test_frames_are_released_in_release_order_with_their_capture_stamp():
    c = cam(seed=5)
    target, own = pose_at(1.5, 0.0)
    out = []
    for k in range(100):
        t = k * TS
        frame = c.capture(t, target, own)
        assert frame.t == t                                   # rule 4: the capture stamp
        out += [(t, f) for f in c.pop_due(t)]
    assert out and all(f.release <= t + EPS for t, f in out)
    rel = [f.release for _, f in out]
    assert rel == sorted(rel)
    assert c.counts['released'] == len(out) == 100 - len(c)


@pytest.mark.parametrize('inside, alpha', [(True, 0.5 * math.radians(70.0) - 1e-9),
                                           (False, 0.5 * math.radians(70.0) + 1e-9),
                                           (True, -0.5 * math.radians(70.0) + 1e-9),
                                           (False, -0.5 * math.radians(70.0) - 1e-9)])
def test_field_of_view_boundary_pair(inside, alpha):
    cfg = CameraConfig(fov=math.radians(70.0))
    assert visibility(cfg, 1.5, alpha) == ('' if inside else 'out_of_fov')
    frame = Camera(cfg).capture(0.0, *pose_at(1.5, alpha))
    assert frame.detected is inside
    assert frame.reason == ('' if inside else 'out_of_fov')


@pytest.mark.parametrize('inside, rho', [(True, 5.0 - 1e-9), (False, 5.0 + 1e-9),
                                         (True, 0.3 + 1e-9), (False, 0.3 - 1e-9)])
def test_range_boundary_pair(inside, rho):
    cfg = CameraConfig(range_min=0.3, range_max=5.0)
    frame = Camera(cfg).capture(0.0, *pose_at(rho, 0.2))
    assert frame.reason == ('' if inside else 'out_of_range')
    if inside:
        assert abs(math.hypot(frame.x, frame.y) - rho) < 1e-12


def test_noiseless_frame_is_the_true_relative_pose():
    target = State(0.0, 3.0, 1.0, 0.7)
    own = State(0.0, 1.5, 0.2, 0.3)
    frame = cam().capture(0.0, target, own)
    rho, alpha, phi = formation_outputs(target, own)
    got = relative_outputs(frame.x, frame.y, frame.yaw)
    assert np.allclose(got, (rho, alpha, phi), atol=1e-12)
    assert abs(frame.yaw - 0.4) < 1e-12


def test_noise_and_dropout_statistics_match_their_parameters():
    c = cam(noise_rho=0.02, noise_alpha=0.01, noise_yaw=0.03, dropout=0.1, seed=11)
    target, own = pose_at(2.0, 0.1, 0.2)
    frames = [c.capture(k * TS, target, own) for k in range(20000)]
    got = [f for f in frames if f is not None]
    assert abs(c.counts['dropped'] / 20000 - 0.1) < 0.01
    rho, alpha, yaw = (np.array(v) for v in zip(*[relative_outputs(f.x, f.y, f.yaw)[:2]
                                                  + (f.yaw,) for f in got]))
    for values, truth, sigma in ((rho, 2.0, 0.02), (alpha, 0.1, 0.01), (yaw, 0.2, 0.03)):
        assert abs(values.mean() - truth) < 0.05 * sigma
        assert abs(values.std() / sigma - 1.0) < 0.05


def test_covariance_from_polar_noise():
    xx, xy, _, yx, yy, _, _, _, th = polar_covariance(2.0, 0.0, 0.02, 0.01, 0.03)
    assert (xx, xy, yx) == (0.02 ** 2, 0.0, 0.0)
    assert abs(yy - (2.0 * 0.01) ** 2) < 1e-15 and abs(th - 0.03 ** 2) < 1e-15
    xx, xy, _, _, yy, _, _, _, _ = polar_covariance(2.0, math.pi / 2, 0.02, 0.01, 0.03)
    assert abs(xx - (2.0 * 0.01) ** 2) < 1e-15 and abs(yy - 0.02 ** 2) < 1e-15


# -- the follower with source: relative ------------------------------------------
def tracker(mode='pd', window=1.0, **kw):
    cfg = P.follower_config({'rho_d': 1.5, 'alpha_d': 0.0, 'mode': mode, 'k_rho': 1.5,
                             'k_alpha': 1.5, 'd_rho': -0.135, 'd_alpha': -0.135,
                             'delay_max': 0.6, 'wheelbase': 0.5, **kw})
    return RelativeTracker(Follower(cfg), RelativeConfig(window))


def drive(tr, camera, target, own, steps, target_input=(0.3, 0.05), own_input=None):
    """Run the tracker against a camera; ``own_input = None``: apply its commands."""
    out = []
    for k in range(steps):
        t = k * TS
        target, own = target._replace(t=t), own._replace(t=t)
        camera.capture(t, target, own)
        for f in camera.pop_due(t):
            tr.on_frame(f)
        tr.on_own(own)
        cmd = tr.command()
        out.append((t, cmd, target, own))
        u = own_input or (cmd.v, cmd.beta)
        target = step(target, *target_input, TS, 0.5)
        own = step(own, *u, TS, 0.5)
    return out


def test_the_law_sees_exactly_the_camera_outputs_at_the_capture_stamp():
    tr = tracker()
    run = drive(tr, cam(seed=2), State(0.0, 0.0, 0.0, 0.0), State(0.0, -1.6, 0.1, 0.05), 100)
    truth = {round(t, 6): formation_outputs(tg, ow) for t, _, tg, ow in run}
    checked = 0
    for t, cmd, _, _ in run:
        if cmd.status != 'ok':
            continue
        rho, alpha, phi = truth[round(t - cmd.delay, 6)]      # at the capture stamp
        assert abs(cmd.rho - rho) < 1e-9 and abs(cmd.alpha - alpha) < 1e-9
        assert abs(cmd.phi - phi) < 1e-9
        assert 0.4 - EPS <= cmd.delay <= 0.6 + EPS       # no dropouts: never older
        checked += 1
    assert checked > 90


def test_speed_estimator_is_exact_for_a_target_on_an_arc_without_noise():
    tr = tracker(window=1.0)
    v_L, beta_L = 0.3, 0.0872664626
    run = drive(tr, cam(seed=4), State(0.0, 0.0, 0.0, 0.0), State(0.0, -1.5, 0.0, 0.0), 60,
                target_input=(v_L, beta_L))
    assert run[-1][1].status == 'ok'
    lead = tr.leader
    assert abs(lead.v - v_L) < 1e-9
    assert abs(lead.omega - v_L * math.tan(beta_L) / 0.5) < 1e-9


def test_target_speed_from_a_topic_uses_the_twist_of_the_frames_capture_stamp():
    tr = RelativeTracker(Follower(P.follower_config({'rho_d': 1.5, 'delay_max': 0.6})),
                         RelativeConfig(1.0, 'topic'))
    for k in range(4):
        tr.on_own(State(k * TS, -1.5, 0.0, 0.0))
    tr.on_twist(0.1, 0.3, 0.05)
    tr.on_twist(0.2, 0.4, 0.06)
    tr.on_frame(Frame(0.1, 0.6, '', 1.5, 0.0, 0.0))
    assert (tr.leader.v, tr.leader.omega) == (0.3, 0.05)
    tr.on_frame(Frame(0.3, 0.8, '', 1.5, 0.0, 0.0))          # no twist of 0.3: the newest older
    assert (tr.leader.v, tr.leader.omega) == (0.4, 0.06)
    assert tr.counts['twist_missing'] == 1 and tr.counts['twists_received'] == 2
    with pytest.raises(ValueError, match="target_speed = 'guess' is not one of estimate, topic"):
        RelativeConfig(1.0, 'guess')


def test_rule_2_on_capture_stamps_drops_older_frames_and_counts_them():
    tr = tracker()
    tr.on_own(State(0.0, -1.5, 0.0, 0.0))
    tr.on_own(State(0.1, -1.5, 0.0, 0.0))
    assert tr.on_frame(Frame(0.1, 0.6, '', 1.5, 0.0, 0.0))
    assert not tr.on_frame(Frame(0.0, 0.6, '', 1.5, 0.0, 0.0))       # older: rule 2
    assert not tr.on_frame(Frame(0.1, 0.7, '', 1.5, 0.0, 0.0))       # same stamp
    assert tr.counts['frames_dropped_old'] == 2
    assert tr.leader.t == 0.1                                           # rule 3: the newest
    assert not tr.on_frame(Frame(0.25, 0.7, '', 1.5, 0.0, 0.0))      # no own state there yet
    assert tr.counts['frames_no_history'] == 1
    assert not tr.on_frame(Frame(5.0, 5.5, '', 1.5, 0.0, 0.0))       # beyond future_tolerance
    assert tr.counts['frames_future'] == 1 and tr.counts['frames_no_history'] == 1


def test_losing_the_target_stops_with_the_reason_and_tracking_resumes():
    tr = tracker()
    for k in range(5):
        tr.on_own(State(k * TS, -1.5 + 0.01 * k, 0.0, 0.0, 0.1))
    tr.on_frame(Frame(0.1, 0.5, '', 1.5, 0.0, 0.0))
    assert tr.command().status == 'ok'
    tr.on_frame(Frame(0.2, 0.6, 'out_of_fov'))
    cmd = tr.command()
    assert cmd.status == TARGET_LOST and (cmd.v, cmd.beta, cmd.omega) == (0.0, 0.0, 0.0)
    assert tr.lost == 'out_of_fov' and abs(cmd.delay - 0.2) < EPS
    # an older detection that arrives late does not bring it back (rule 2)
    assert not tr.on_frame(Frame(0.15, 0.6, '', 1.5, 0.0, 0.0))
    assert tr.command().status == TARGET_LOST
    tr.on_frame(Frame(0.3, 0.7, '', 1.5, 0.0, 0.0))
    assert tr.command().status == 'ok'
    c = tr.counts
    assert c['target_lost_steps'] == 2 and c['frames_no_target'] == 1
    assert c['stopped_steps'] == 2 and c['steps'] == 4


def test_a_missing_frame_stream_goes_stale():
    tr = tracker()
    tr.on_own(State(0.0, -1.5, 0.0, 0.0))
    tr.on_frame(Frame(0.0, 0.5, '', 1.5, 0.0, 0.0))
    tr.on_own(State(1.6, -1.5, 0.0, 0.0))
    assert tr.command().status == 'stale'                  # older than leader_timeout 1.5 s


# -- refusals -------------------------------------------------------------------
@pytest.mark.parametrize('kw, words', [
    ({'delay_min': 0.0}, ['delay_min = 0.0 s', '> 0']),
    ({'delay_min': 0.5, 'delay_max': 0.4}, ['delay_max = 0.4 s', 'delay_min = 0.5 s']),
    ({'fov': 0.0}, ['fov = 0.0 rad', '(0, 2 pi]']),
    ({'range_min': 2.0, 'range_max': 2.0}, ['range_max = 2.0 m', 'range_min = 2.0 m']),
    ({'dropout': 1.0}, ['dropout = 1.0', '[0, 1)']),
    ({'noise_rho': -0.1}, ['noise_rho = -0.1', '>= 0']),
    ({'ts': 0.0}, ['ts = 0.0 s', '> 0']),
])
def test_bad_camera_parameters_are_refused_naming_value_and_bound(kw, words):
    with pytest.raises(ValueError) as exc:
        CameraConfig(**kw)
    for w in words:
        assert w in str(exc.value), str(exc.value)


def test_camera_parameter_table_refuses_out_of_range_values():
    with pytest.raises(ValueError, match=r'dropout = 1.5 is outside \[0.0, 1.0\]'):
        P.camera_config({'dropout': 1.5})
    assert P.camera_config({}) == CameraConfig()


def _cfg(**kw):
    return P.follower_config({'rho_d': 1.5, 'k_rho': 1.5, 'k_alpha': 1.5, 'd_rho': -0.135,
                              'd_alpha': -0.135, 'delay_max': 0.6, **kw})


def test_source_relative_start_up_checks():
    rel = P.relative_config({'source': 'relative'})
    assert rel == RelativeConfig(1.0)
    assert P.relative_config({}) is None
    assert P.source_errors(_cfg(), None) == []
    assert P.source_errors(_cfg(), rel, 0.6) == []
    # the worst camera delay must be covered by the certified bound (boundary pair)
    assert P.source_errors(_cfg(delay_max=0.6), rel, 0.6 + 1e-6)
    [e] = P.source_errors(_cfg(delay_max=0.5), rel, 0.6)
    assert "camera's worst delay 0.6 s" in e and 'delay_max = 0.5 s' in e
    [e] = P.source_errors(_cfg(mode='uncompensated', d_rho=0.0, d_alpha=0.0), rel)
    assert "mode = 'uncompensated' with source = 'relative'" in e
    [e] = P.source_errors(_cfg(delay_max=0.0, mode='predictor'), rel)
    assert 'delay_max = 0.0 s with source = relative' in e
    with pytest.raises(ValueError, match=r"source = 'camera' is not one of leader, relative"):
        P.relative_config({'source': 'camera'})
    with pytest.raises(ValueError, match=r'speed_window = 0.0 s must lie in \(0, 10\]'):
        P.relative_config({'source': 'relative', 'speed_window': 0.0})
