"""Convoy scenarios, the per-agent step over time and the scenario machinery (no ROS)."""
import json
import math
import re
import subprocess
import sys

from merlin.sim import scenario as S
from merlin.sim.lockstep import PeerInput, step_ns, StepGate
from merlin.sim.model import Limits
from merlin_convoy import params as P
from merlin_convoy.agent import (AgentConfig, ConvoyAgent, Message, message_step, missed_steps,
                                 target_of)
from merlin_convoy.decentralized import AgentParams
from merlin_convoy.scenario import params_doc
from merlin_convoy.sim import applied, simulate
import pytest
import yaml

CONVOY = ['convoy_deploy', 'convoy_join', 'convoy_centralized_static', 'convoy_centralized_shrink',
          'convoy_centralized_moving', 'convoy_decentralized', 'convoy_experiment']


@pytest.mark.parametrize('name', CONVOY)
def test_every_shipped_convoy_scenario_loads_with_the_convoy_plugin(name):
    scn = S.load(name)
    assert scn.controller.__name__ == 'merlin_convoy.scenario_plugin'
    assert len(scn.robots) == {'convoy_deploy': 10, 'convoy_join': 8, 'convoy_experiment': 3,
                               'convoy_decentralized': 4}.get(name, 5)
    assert (scn.offline_only is None) == (name in ('convoy_decentralized', 'convoy_experiment'))


def test_formation_scenarios_still_load_with_the_formation_plugin():
    for name in ('v_formation', 'p_type', 'one_follower'):
        assert S.load(name).controller.__name__ == 'merlin_formation.scenario_plugin'


@pytest.mark.parametrize('k, every, expect', [
    (0, 1, None), (1, 1, 0), (2, 1, 1), (57, 1, 56),
    (0, 20, None), (1, 20, 0), (20, 20, 0), (21, 20, 20), (40, 20, 20), (41, 20, 40)])
def test_message_step_is_the_last_sending_step_before_k(k, every, expect):
    assert message_step(k, every) == expect


@pytest.mark.parametrize('t_prev, t, ts, expect', [
    (0.0, 0.01, 0.01, 0), (0.0, 0.02, 0.01, 1), (4.99, 5.03, 0.01, 3),
    (1.0, 1.1, 0.1, 0), (1.0, 1.3, 0.1, 2),
    (1.0, 1.149, 0.1, 0), (1.0, 1.151, 0.1, 1),      # the nearest whole number of periods
    (1.0, 1.0, 0.1, 0), (1.0, 0.5, 0.1, 0)])           # never negative
def test_missed_steps_are_the_whole_periods_between_two_own_stamps_less_one(t_prev, t, ts, expect):
    assert missed_steps(t_prev, t, ts) == expect


def test_peer_input_releases_the_required_earlier_step_and_parks_without_it():
    ts = 0.01
    need = PeerInput('/merlin2/convoy/gamma',
                     lambda t_ns: None if t_ns == 0 else step_ns(message_step(
                         int(round(t_ns / step_ns(1, ts))), 20), ts))
    gate = StepGate([need])
    gate.on_own(0, 'own0')
    assert [s[0] for s in gate.ready_steps()] == [0]          # step 0 needs no message
    gate.on_own(step_ns(1, ts), 'own1')
    assert list(gate.ready_steps()) == []                     # parked: no message of step 0
    assert 'stamped t = 0.000 s' in gate.waiting_for()
    need.on_data(0, 'gamma0')
    steps = list(gate.ready_steps())
    assert steps == [(step_ns(1, ts), 'own1', {'/merlin2/convoy/gamma': ['gamma0']})]
    need.on_data(0, 'again')
    assert need.duplicates == 1


def _agent(**kw):
    return ConvoyAgent(AgentConfig(**kw))


def test_a_stale_neighbour_is_dropped_and_said():
    ag = _agent(stale_after=0.5)
    tg = target_of(0.0, 0.0, 0.0, 0.0, 2.5, 0.0)
    fresh = Message(0.99, 0.0, 2.5, math.pi, 0.4, 0.0)
    old = Message(0.49, -2.5, 0.0, -math.pi / 2, 0.4, 0.0)        # 0.51 s > stale_after
    out = ag.step(1.0, (2.5, 0.0, math.pi / 2), fresh, old, tg)
    assert out.status == 'holding circle: no fresh data from behind'
    assert ag.counts['stale_behind'] == 1 and ag.counts['stale_ahead'] == 0
    just = Message(0.5, -2.5, 0.0, -math.pi / 2, 0.4, 0.0)         # 0.5 s: still fresh
    assert ag.step(1.0, (2.5, 0.0, math.pi / 2), fresh, just, tg).status == 'ok'
    assert ag.step(1.0, (2.5, 0.0, math.pi / 2), None, None, tg).status == \
        'holding circle: no fresh data from ahead and behind'


def test_a_nan_pose_never_reaches_the_wheels():
    ag = _agent()
    tg = target_of(0.0, 0.0, 0.0, 0.0, 2.5, 0.0)
    out = ag.step(1.0, (math.nan, 0.0, 0.0), None, None, tg)
    assert math.isfinite(out.v) and math.isfinite(out.beta)


@pytest.mark.parametrize('kw, msg', [
    ({'comm_every': 0}, 'comm_every = 0 must be an integer >= 1 step'),
    ({'gamma0': (2.5, 0.0)}, 'gamma0 v = 2.5 is outside [v_min, v_max] = [0.0, 2.0] m/s'),
    ({'gamma0': (0.4, 0.31)}, 'gamma0 beta = 0.31 is outside +-beta_max = +-0.3 rad'),
    ({'comm_every': 20, 'stale_after': 0.19}, 'stale_after = 0.19 s must be >= comm_every * ts'),
    ({'mode': 'locker'}, "mode = 'locker' is not one of decentralized, centralized"),
])
def test_bad_agent_settings_are_refused_naming_the_bound(kw, msg):
    with pytest.raises(ValueError, match=re.escape(msg)):
        AgentConfig(**kw)


@pytest.mark.parametrize('gamma0, ok', [((0.4, 0.3), True), ((0.4, 0.3000001), False),
                                        ((2.0, 0.0), True), ((2.0000001, 0.0), False)])
def test_gamma0_boundary_pairs(gamma0, ok):
    if ok:
        AgentConfig(gamma0=gamma0)
    else:
        with pytest.raises(ValueError, match='gamma0'):
            AgentConfig(gamma0=gamma0)


@pytest.mark.parametrize('values, msg', [
    ({'weights': [1.0, 2.0]}, r'weights = \[1.0, 2.0\] must hold 5 numbers'),
    ({'balance_cost': 'sin'}, "balance_cost = 'sin' is not one of cos, gap"),
    ({'t_f': 0.0}, r't_f = 0.0 is outside \[0.0001, 100.0\] s'),
    ({'comm_every': 0}, r'comm_every = 0 is outside \[1, 100000\]'),
])
def test_agent_parameters_are_checked_as_the_node_checks_them(values, msg):
    with pytest.raises(ValueError, match=msg):
        P.agent_config(values)


def test_target_schedule_parameters_are_checked():
    with pytest.raises(ValueError, match=r'phase_vx = \[0.0\] must hold 2 numbers'):
        P.schedule({'phase_t0': [0.0, 5.0], 'phase_vx': [0.0]})
    with pytest.raises(ValueError, match='phases\\[0\\].t0 must be 0 s'):
        P.schedule({'phase_t0': [1.0], 'phase_vx': [0.0], 'phase_vy': [0.0],
                    'phase_r_rate': [0.0]})
    s = P.schedule({'phase_t0': [0.0, 10.0], 'phase_vx': [0.0, 0.05], 'phase_vy': [0.0, 0.0],
                    'phase_r_rate': [0.0, 0.1], 'r0': 2.5})
    assert s.r(15.0) == pytest.approx(3.0) and list(s.c(15.0)) == pytest.approx([0.25, 0.0])


def test_the_sim_applies_what_the_monitor_computes():
    lim = Limits(0.25, 2.0, 0.3)
    v, b, om, state = applied(0.5, 0.5 * math.tan(0.2) / 0.25, 0.0, lim)
    assert (v, om) == (0.5, pytest.approx(0.5 * math.tan(0.2) / 0.25)) and b == pytest.approx(0.2)
    v, b, om, state = applied(3.0, 0.0, 0.0, lim)              # saturated (3.5)
    assert v == 2.0 and b == 0.0


def test_convoy_scenario_files_refuse_bad_keys_and_values(tmp_path):
    base = yaml.safe_load(S.resolve('convoy_experiment').read_text())

    def load(mutate):
        doc = yaml.safe_load(yaml.safe_dump(base))
        mutate(doc)
        f = tmp_path / 'c.yaml'
        f.write_text(yaml.safe_dump(doc))
        return S.load(str(f))
    with pytest.raises(S.ScenarioError, match="unknown parameter 'comm_evry'.*comm_every"):
        load(lambda d: d['/**/convoy_agent']['ros__parameters'].update(comm_evry=5))
    with pytest.raises(S.ScenarioError, match='agents = 2 must be >= 3'):
        load(lambda d: d['merlin_scenario']['ros__parameters'].update(agents=2))
    with pytest.raises(S.ScenarioError, match='ts = 0.02 s must equal the sim ts = 0.01 s'):
        load(lambda d: d['/**/convoy_agent']['ros__parameters'].update(ts=0.02))
    with pytest.raises(S.ScenarioError, match="placement = 'grid' is not one of"):
        load(lambda d: d['merlin_scenario']['ros__parameters'].update(placement='grid'))
    with pytest.raises(S.ScenarioError, match="controller = 'swarm' is not one of convoy, "
                       'formation'):
        load(lambda d: d['merlin_scenario']['ros__parameters'].update(controller='swarm'))


def test_params_doc_gives_every_agent_its_ring_and_the_sim_the_drawn_poses():
    scn = S.load('convoy_decentralized')
    doc = params_doc(scn)
    assert doc['/sim']['ros__parameters']['robots'] == ['merlin1', 'merlin2', 'merlin3',
                                                        'merlin4']
    assert doc['/merlin1/convoy_agent']['ros__parameters']['ahead'] == 'merlin2'
    assert doc['/merlin1/convoy_agent']['ros__parameters']['behind'] == 'merlin4'
    assert doc['/merlin4/convoy_agent']['ros__parameters']['ahead'] == 'merlin1'
    pose = doc['/sim']['ros__parameters']['merlin3']['initial_pose']
    assert tuple(pose) == scn.initial['merlin3']
    assert list(doc)[-1] == '/merlin4/convoy_agent'        # after the file's own keys


def test_seed_and_agents_options_redraw_the_ring():
    scn = S.load('convoy_decentralized')
    other = scn.controller.with_options(scn, seed=3, agents=6)
    assert len(other.robots) == 6 and other.seed == 3
    assert other.initial['merlin1'] != scn.initial['merlin1']


def test_offline_scenario_of_the_experiment_is_deterministic_and_keeps_clear():
    scn = S.load('convoy_experiment')
    a, counts = simulate(scn, 12.0)
    b, _ = simulate(scn, 12.0)
    assert (a.x == b.x).all() and (a.beta == b.beta).all()
    assert counts['merlin1']['steps'] == 1201 and counts['merlin1']['stale_ahead'] == 0
    assert a.min_distance.min() > 0.5
    assert abs(a.beta).max() <= 0.3
    # the target stays inside the ring: every agent within 0.5 m of the desired radius
    assert abs(a.radial_error[-1]).max() < 0.5


def test_merlin_scenario_offline_prints_the_convoy_summary_keys(tmp_path):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', 'convoy_experiment',
                          '--offline', '--json', '--no-plot', '--duration', '12',
                          '--out', str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    for key in ('radial_rms', 'radial_max', 'spacing_max', 'min_distance', 'effort', 'agents',
                'windows'):
        assert key in s
    # the windows of the phases that lie inside the 12 s (the later ones are empty: null)
    assert s['windows'][0] == [5.0, 10.0] and s['radial_rms'] is not None
    assert set(s['agents']) == {'merlin1', 'merlin2', 'merlin3'}


def test_an_offline_only_scenario_refuses_to_run_as_nodes(tmp_path):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'scenario', 'convoy_deploy',
                          '--out', str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "offline_case 'deploy' has no cars to run as nodes" in out.stderr


def test_agent_defaults_are_the_texts():
    p = AgentParams()
    assert (p.t_f, p.dt, p.mu, p.beta_max, p.weights) == (2.0, 0.01, 0.001, 0.3,
                                                          (5.0, 10.0, 1.0, 30.0, 8.0))


def test_headings_option_of_a_convoy_scenario(tmp_path):
    import math as m
    base = yaml.safe_load(S.resolve('convoy_experiment').read_text())

    def load(**meta):
        doc = yaml.safe_load(yaml.safe_dump(base))
        doc['merlin_scenario']['ros__parameters'].update(meta)
        f = tmp_path / 'h.yaml'
        f.write_text(yaml.safe_dump(doc))
        return S.load(str(f))
    tang = load()
    for r in tang.robots:
        x, y, th = tang.initial[r]
        assert m.isclose(m.remainder(th - m.atan2(y, x) - m.pi / 2, 2 * m.pi), 0.0, abs_tol=1e-12)
    assert all(p[2] == 0.0 for p in load(headings='uniform').initial.values())
    ready = load(headings='readiness', heading_deviation=0.05)
    for r in ready.robots:
        x, y, th = ready.initial[r]
        assert m.remainder(th - m.atan2(y, x) - m.pi / 2, 2 * m.pi) == pytest.approx(0.05)
        assert (x, y) == tang.initial[r][:2]
    with pytest.raises(S.ScenarioError, match="headings = 'inward' is not one of"):
        load(headings='inward')
    with pytest.raises(S.ScenarioError, match='heading_deviation is only used with headings'):
        load(heading_deviation=0.05)


def test_convoy_plan_writes_gamma_star_for_the_agents(tmp_path):
    out_file = tmp_path / 'gamma.yaml'
    out = subprocess.run([sys.executable, '-m', 'merlin', 'convoy_plan', 'convoy_experiment',
                          '--dt', '0.01', '--max-iter', '5', '--json', '--out', str(out_file)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert all(b <= a for a, b in zip(res['J'], res['J'][1:]))          # Armijo: monotone
    assert res['iterations'] == len(res['J']) - 1 >= 1
    assert '[convoy_plan] iteration   0  J = ' in out.stderr
    doc = yaml.safe_load(out_file.read_text())
    params = doc['/**/convoy_agent']['ros__parameters']
    assert params == {'mode': 'centralized', 'gamma_star': res['gamma']}
    cfg = P.agent_config(params)                  # the agents accept it
    assert cfg.mode == 'centralized' and cfg.gamma_star == tuple(res['gamma'])


@pytest.mark.parametrize('argv, msg', [
    (['--agents', '2'], '--agents 2 must be >= 3'),
    (['--dt', '0'], '--dt 0.0 must be > 0 s'),
    (['--max-iter', '0'], '--max-iter 0 must be >= 1'),
])
def test_convoy_plan_refuses_bad_arguments(argv, msg):
    out = subprocess.run([sys.executable, '-m', 'merlin', 'convoy_plan', 'convoy_experiment',
                          *argv], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and msg in out.stderr, out.stderr
