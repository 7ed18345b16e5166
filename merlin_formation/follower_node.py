"""
``follower``: one robot's delay-compensating formation controller.

Subscribes ``leader/odom`` (the leader's odometry, possibly delayed) and
``odom`` (its own); on every own odometry message it runs
:class:`merlin_formation.control.Follower` and publishes ``cmd_vel``
(``geometry_msgs/TwistStamped``: linear.x = v, angular.z = v tan(beta)/l)
and ``formation`` (``diagnostic_msgs/DiagnosticArray``: rho, alpha, phi,
their desired values, the measured delay, the mode and the counters).

    ros2 run merlin follower --ros-args --params-file config/v_formation.yaml -r __ns:=/merlin2

With ``lockstep: true`` (set by ``merlin scenario``, never on robots) the
follower is a controller of the step protocol (docs/lockstep.md): it
computes the step of an own odometry message only when that step's leader
data is complete -- the leader odometry of the same stamp on a direct link,
or, with ``leader_acked: true``, the delay buffer's ack of the step and
every message it announces -- and feeds the law exactly those messages.
Its watchdog stop is marked ``frame_id: watchdog`` and never answers a step.

Monitoring, each published at most once per period of wall time (parameters
with defaults: 0 = every step), so that none costs a measurable share of a
lockstep run:

``formation/values`` (``std_msgs/Float64MultiArray``, every ``values_period`` = 0.1 s)
    plottable numbers, ``data[i]`` in the order of
    :data:`merlin_formation.monitoring.VALUE_FIELDS` (``layout.dim[0].label``
    names them): t [s], rho [m], alpha [rad], phi [rad], rho_d [m],
    alpha_d [rad], e_rho [m], e_alpha [rad], delay [s], v [m/s], beta [rad],
    omega [rad/s], ok (1 = tracking), saturated (1 = clipped by (3.5)).
``/diagnostics`` (every ``diagnostics_period`` = 1.0 s)
    the ``formation`` status, named by the fully qualified node name
    (``/merlin2/follower``).
``/formation_markers`` (``visualization_msgs/MarkerArray``, every ``markers_period`` = 0.5 s)
    marker namespace = the fully qualified node name; id 0: the desired slot (sphere), id 1:
    the link leader -> follower (line), both as the follower sees them
    (newest, delayed, leader data), in ``markers_frame`` (default ``odom``:
    the one frame of both odometries, which the law compares).
``/tf`` (every ``tf_period`` = 0.1 s, only where ``tf2_msgs`` is importable: it is not on PyPI)
    ``<prefix>/odom`` -> ``<prefix>/base_link`` from the own odometry.

``frame_prefix`` (default: the namespace, ``merlin2/``) makes the frame ids
unique; the command is stamped in ``<prefix>/base_link``.

With ``source: relative`` (Sec. 3.7.3, no communication) the follower reads
no leader odometry: it subscribes ``target/pose``
(``geometry_msgs/PoseWithCovarianceStamped``, the target's pose in the own
base frame, stamped at capture time; a ``camera`` node publishes it) and
runs :class:`merlin_formation.relative.RelativeTracker` (rules 1-4 on the
capture stamps, the documented target speed estimator or ``target/twist``
with ``target_speed: topic``, stop with status
``target_lost`` when the newest frame holds no target).

Bad data (docs/reliability.md): every leader, own, frame and twist
message is checked where it enters the library (non-finite values, stamps
beyond the receiver's time plus ``future_tolerance``, rule 2); a rejected
one is counted in the ``formation`` report and never reaches ``cmd_vel``.  A
rejected own odometry message is not answered (the watchdog stops the robot
if no valid one follows within ``own_timeout``).  While the measured delay
exceeds ``delay_max`` the report says ``stability_guarantee: does not hold``
at level WARN.  ``stamp_offset`` (free run only) injects clock skew: the
node acts as if its clock were offset by that much.

Cascades (docs/reliability.md): with ``leader_reports: true`` (set
by ``merlin scenario`` without lockstep for every follower whose leader is
itself a follower, remapped to ``/<leader>/formation``) the follower also subscribes
``leader/formation`` (``DiagnosticArray``, the leader's own report, one per
leader step).  In free run, while the newest report is at most
``leader_timeout`` old and says that the leader stopped because it lost its
data (``stale``, ``no_leader``, ``no_history``, ``target_lost``,
``upstream_stopped``), the follower stops with status ``upstream_stopped``
and says once which robot lost its data; it resumes on the first own step
after a report that says otherwise, or after ``leader_timeout`` of silence
(then it follows the leader's odometry alone).  Its report carries
``upstream_status``, ``upstream_root``, ``upstream_root_status`` and the
``upstream_*`` counts.  In lockstep the reports are counted
(``upstream_ignored``) and ignored: a lockstep run has no stale data, and
the step protocol does not order reports with the steps.
"""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import TwistStamped
from merlin.ros_util import (check_parked, declare_table, DiagReport, fill_cmd, lockstep_qos,
                             node_options, now_sec, odom_to_state, own_watchdog, run,
                             set_result, stamp_to_sec, StartupError, updated)
from merlin.sim.lockstep import ACK_SUFFIX, AckedInput, DirectInput, stamp_ns, StepGate
from merlin_formation import params as P
from merlin_formation.control import (Follower, Upstream, UPSTREAM_STOPPED, upstream_text)
from merlin_formation.monitoring import (desired_position, Every, frame_prefix, VALUE_NAMES,
                                         values_vector)
from merlin_formation.relative import REASON_TEXT, RelativeTracker, TARGET_LOST
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

WHY = {'no_own_state': 'no own odometry yet', 'no_leader': 'no leader data yet',
       'stale': 'leader data too old', 'no_history': 'own state at the leader stamp not stored',
       'too_close': 'closer to the leader than rho_min', TARGET_LOST: 'target lost',
       UPSTREAM_STOPPED: 'the leader lost its data'}


def configure(values):
    """
    Pure check of the follower parameters: ``(cfg, warnings)`` or ``ValueError``.

    Refuses gains outside the stability region (3.15)/(3.23) for
    ``delay_max`` with a message that names the bound.
    """
    cfg = P.follower_config(values)
    errors, warnings, _ = P.gain_errors(cfg)
    errors += P.source_errors(cfg, P.relative_config(values))
    offset = P.merged(P.FOLLOWER, values)
    if offset['lockstep'] and offset['stamp_offset'] != 0.0:
        errors.append(f"stamp_offset = {offset['stamp_offset']} s with lockstep: the lockstep "
                      'has one clock; clock skew is a free-run fault (set stamp_offset: 0)')
    if errors:
        raise ValueError('; '.join(errors))
    return cfg, warnings


class FollowerNode(Node):

    def __init__(self, **kw):
        super().__init__('follower', **kw)
        values = declare_table(self, P.FOLLOWER)
        try:
            cfg, warnings = configure(values)
        except ValueError as exc:
            raise StartupError(f'{self.get_fully_qualified_name()}: {exc}') from None
        for w in warnings:
            self.get_logger().warning(f'gains stable but oscillatory: {w}')
        self.get_logger().info(
            f'mode {cfg.mode}, rho_d {cfg.rho_d} m, alpha_d {cfg.alpha_d} rad, gains '
            f'k_rho {cfg.gains.k_rho} k_alpha {cfg.gains.k_alpha} d_rho {cfg.gains.d_rho} '
            f'd_alpha {cfg.gains.d_alpha}, {P.certified_text(cfg)}')
        self.own_timeout = values['own_timeout']
        self.stamp_offset = float(values['stamp_offset'])     # [s] injected clock skew
        if self.stamp_offset:
            self.get_logger().warning(f'stamp_offset {self.stamp_offset} s: acting as if this '
                                      'host clock were skewed by that much (fault injection)')
        self.follower = Follower(cfg)
        self.relative = P.relative_config(values)
        # law: the follower itself, or the follower fed by camera frames (source: relative)
        self.law = (self.follower if self.relative is None
                    else RelativeTracker(self.follower, self.relative))
        if self.relative is not None:
            from geometry_msgs.msg import PoseWithCovarianceStamped
            from merlin_formation.camera_node import frame_from_msg
            lead_type, lead_topic = PoseWithCovarianceStamped, 'target/pose'
            self.feed = lambda m, **t: self.law.on_frame(frame_from_msg(m), **t)
            speed = (f"from {self.resolve_topic_name('target/twist')}"
                     if self.relative.target_speed == 'topic'
                     else f'estimated over {self.relative.speed_window} s')
            self.get_logger().info('source relative: target pose on '
                                   f"{self.resolve_topic_name('target/pose')}, speed {speed}")
        else:
            lead_type, lead_topic = Odometry, 'leader/odom'
            self.feed = lambda m, **t: self.follower.on_leader(odom_to_state(m), **t)
        self.last_status = None
        self.last_guarantee = None
        self.next_spike_log, self.logged_spikes = -math.inf, 0     # log_spike's rate limit
        self.last_own_wall = None
        self.watchdog_stopped = False
        self.cmd = TwistStamped()               # the newest answer (lockstep: of answered_ns)
        self.stop_cmd = TwistStamped()          # the watchdog's stop, never an answer
        self.answered_ns = None
        self.repeated_answers = 0
        self.diag = DiagReport(self.get_fully_qualified_name(), self.get_namespace())
        self.pub_cmd = self.create_publisher(TwistStamped, 'cmd_vel', 50)
        # lockstep: transient local, so that the monitor gets every step's report even when
        # its reader matches after the first steps (it is an observer: docs/lockstep.md)
        self.pub_form = self.create_publisher(DiagnosticArray, 'formation',
                                              lockstep_qos() if values['lockstep'] else 50)
        self.setup_monitoring(values)
        self.gate = None
        self.upstream_ignored = None        # lockstep with leader_reports: reports ignored
        self.last_silent = False
        if values['leader_reports']:
            topic = self.resolve_topic_name('leader/formation')
            if values['lockstep']:
                self.upstream_ignored = 0
                self.get_logger().info(f'leader reports on {topic}: ignored in lockstep')
            else:
                self.follower.upstream = Upstream()
                self.get_logger().info(f'leader reports on {topic}: stopping while the leader '
                                       'reports that it lost its data')
            self.create_subscription(DiagnosticArray, 'leader/formation', self.on_upstream, 10)
        twist = self.relative is not None and self.relative.target_speed == 'topic'
        if values['lockstep']:
            acked = values['leader_acked']
            self.leader_in = AckedInput('leader') if acked else DirectInput('leader')
            self.gate = StepGate([self.leader_in])
            if twist:       # target/twist: a second acked input of the same camera
                self.twist_in = AckedInput('twist')
                self.gate.inputs.insert(0, self.twist_in)
                self.sub_twist('target/twist', lambda m: (self.twist_in.on_data(m),
                                                          self.run_steps()))
                self.create_subscription(
                    PointStamped, self.resolve_topic_name('target/twist') + ACK_SUFFIX,
                    lambda m: (self.twist_in.on_ack(stamp_ns(m.header.stamp), m.point.x,
                                                    m.header.frame_id), self.run_steps()),
                    lockstep_qos())
            self.create_subscription(lead_type, lead_topic, self.on_leader_step,
                                     lockstep_qos() if acked else 50)
            if acked:
                self.create_subscription(PointStamped,
                                         self.resolve_topic_name(lead_topic) + ACK_SUFFIX,
                                         self.on_ack, lockstep_qos())
            self.create_subscription(Odometry, 'odom', self.on_own_step, 50)
            self.parked_since = (None, 0.0)
            self.create_timer(1.0, self.check_parked,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
            self.get_logger().info('lockstep controller; leader data '
                                   + ('acked by its source' if acked else 'direct'))
        else:
            if twist:
                self.sub_twist('target/twist', self.feed_twist)
            self.create_subscription(lead_type, lead_topic, self.on_leader, 50)
            self.create_subscription(Odometry, 'odom', self.on_own, 50)
        self.add_on_set_parameters_callback(self.on_set)
        self.create_timer(max(self.own_timeout / 2.0, 0.05), self.watchdog)

    def on_set(self, changes):
        if any(c.name in ('lockstep', 'leader_acked', 'source', 'target_speed', 'leader_reports')
               for c in changes):
            return set_result('lockstep, leader_acked, source, target_speed and leader_reports '
                              'are fixed at start; restart the follower to change them')
        if any(c.name == 'stamp_offset' for c in changes):
            return set_result('stamp_offset (fault injection) is fixed at start; restart the '
                              'follower to change it')
        try:
            cfg, warnings = configure(updated(self, P.FOLLOWER, changes))
        except ValueError as exc:
            return set_result(str(exc))
        for w in warnings:
            self.get_logger().warning(f'gains stable but oscillatory: {w}')
        self.follower.cfg = cfg
        if self.relative is not None:
            self.relative = self.law.cfg = P.relative_config(updated(self, P.FOLLOWER, changes))
        for c in changes:
            if c.name == 'own_timeout':
                self.own_timeout = c.value
            elif c.name in self.every:
                self.every[c.name].period = float(c.value)
                self.next_output = -math.inf
            elif c.name == 'frame_prefix':
                self.set_frames(c.value)
            elif c.name == 'markers_frame':
                for m in self.markers.markers:
                    m.header.frame_id = c.value
        return set_result(None)

    def clock(self):
        """Return the node's time [s] skewed by ``stamp_offset``: the clock of the checks."""
        return now_sec(self) + self.stamp_offset

    def own_state(self, msg):
        """Return the own odometry as the law sees it: stamped by this (maybe skewed) host."""
        s = odom_to_state(msg)
        return s._replace(t=s.t + self.stamp_offset) if self.stamp_offset else s

    def on_leader(self, msg):
        self.feed(msg, clock=self.clock())

    def on_upstream(self, msg):
        """``leader/formation``: the leader's own report (free run: fed to the law)."""
        if self.upstream_ignored is not None:
            self.upstream_ignored += 1
            return
        if not msg.status:
            self.follower.upstream.reject()     # a message without a status holds no report
            return
        st = msg.status[0]
        kv = {v.key: v.value for v in st.values}
        source = st.hardware_id.strip('/') or st.name
        self.follower.on_upstream(stamp_to_sec(msg.header.stamp),
                                  source, kv.get('status', ''), kv.get('upstream_root', ''),
                                  kv.get('upstream_root_status', ''), clock=self.clock())

    def sub_twist(self, topic, callback):
        from geometry_msgs.msg import TwistStamped
        self.create_subscription(TwistStamped, topic, callback,
                                 lockstep_qos() if self.gate is not None else 50)

    def feed_twist(self, msg):
        """``target/twist``: the target speed of the frame with the same capture stamp."""
        self.law.on_twist(stamp_to_sec(msg.header.stamp), msg.twist.linear.x,
                          msg.twist.angular.z)

    def on_own(self, msg):
        if not self.law.on_own(self.own_state(msg), clock=self.clock()):
            return              # rejected and counted: not answered, the watchdog runs on
        self.last_own_wall = now_sec(self)
        self.watchdog_stopped = False
        self.answer(self.law.command(), msg.header.stamp)

    def answer(self, cmd, stamp):
        """Publish the command stamped like the own odometry it answers, and the report."""
        fill_cmd(self.cmd, cmd.t, cmd.v, cmd.omega, self.base_frame)
        self.cmd.header.stamp.sec, self.cmd.header.stamp.nanosec = stamp.sec, stamp.nanosec
        self.pub_cmd.publish(self.cmd)
        self.report(cmd)

    # -- lockstep (docs/lockstep.md) -------------------------------------------
    def on_leader_step(self, msg):
        if isinstance(self.leader_in, AckedInput):
            self.leader_in.on_data(msg)
        else:
            self.leader_in.on_data(stamp_ns(msg.header.stamp), msg)
        self.run_steps()

    def on_ack(self, msg):
        self.leader_in.on_ack(stamp_ns(msg.header.stamp), msg.point.x, msg.header.frame_id)
        self.run_steps()

    def on_own_step(self, msg):
        self.last_own_wall = now_sec(self)
        self.watchdog_stopped = False
        t_ns = stamp_ns(msg.header.stamp)
        if t_ns == self.answered_ns:
            # the sim resends the odometry of a step it has no answer of: the answer went
            # out before this writer matched the sim's reader (volatile), so send it again
            self.repeated_answers += 1
            self.pub_cmd.publish(self.cmd)
        self.gate.on_own(t_ns, msg)
        self.run_steps()

    def run_steps(self):
        for t_ns, own, inputs in self.gate.ready_steps():
            for m in inputs.get('twist', ()):
                self.feed_twist(m)
            t_step = stamp_to_sec(own.header.stamp)     # the receiver's time of the step
            for m in inputs['leader']:
                self.feed(m, now=t_step)
            self.law.on_own(odom_to_state(own), now=t_step)
            self.answered_ns = t_ns
            self.answer(self.law.command(), own.header.stamp)

    def check_parked(self):
        """Say once per step what a step parked for over a second (wall) waits for."""
        check_parked(self)

    def watchdog(self):
        """Own odometry silent for own_timeout (node clock): command a stop, say so once."""
        own_watchdog(self, self.stop_cmd)

    def report(self, cmd):
        cfg = self.follower.cfg
        if cmd.status != self.last_status:
            if cmd.status == 'ok':
                how = 'resumed' if self.last_status is not None else 'from the first step'
                self.get_logger().info(f'tracking {how} (delay {cmd.delay:.2f} s)')
            elif cmd.status == 'stale':
                self.get_logger().warning(
                    f'{"newest camera frame" if self.relative else "leader data"} '
                    f'{cmd.delay:.2f} s old > leader_timeout {cfg.leader_timeout} s: '
                    'stopping the robot until fresh data arrives')
            elif cmd.status == UPSTREAM_STOPPED:
                self.get_logger().warning(
                    f'{upstream_text(self.follower.upstream.report)}: stopping the robot until '
                    'its leader tracks again')
            elif cmd.status == TARGET_LOST:
                self.get_logger().warning(
                    f'stopped: target lost: {REASON_TEXT.get(self.law.lost, self.law.lost)} '
                    f'(frame captured at t = {self.law.newest_t:.2f} s); resuming when it is '
                    'seen again')
            else:
                self.get_logger().warning(f'stopped: {WHY[cmd.status]}')
            if self.last_status == UPSTREAM_STOPPED and cmd.status == 'ok':
                self.log_upstream_resumed()
            self.last_status = cmd.status
        up = self.follower.upstream
        if up is not None and up.silent != self.last_silent:
            self.last_silent = up.silent
            if up.silent:
                self.get_logger().warning(
                    f'no report of leader {up.report.source} for {cmd.t - up.report.t:.2f} s > '
                    f'leader_timeout {cfg.leader_timeout} s: following its odometry alone')
        guarantee = self.follower.guarantee_holds
        if not guarantee and self.last_guarantee is not False:
            self.log_spike(cmd.delay, cfg.delay_max)
        self.last_guarantee = guarantee
        level = (DiagnosticStatus.OK if cmd.status == 'ok' and guarantee
                 else DiagnosticStatus.WARN)
        values = {'rho': cmd.rho, 'alpha': cmd.alpha, 'phi': cmd.phi,
                  'rho_d': cfg.rho_d, 'alpha_d': cfg.alpha_d,
                  'e_rho': cmd.rho - cfg.rho_d, 'e_alpha': cmd.alpha - cfg.alpha_d,
                  'delay': cmd.delay, 'mode': cfg.mode, 'status': cmd.status,
                  'v': cmd.v, 'beta': cmd.beta, 'saturated': cmd.saturated}
        lead = self.follower.leader
        values['leader_stamp'] = lead.t if lead is not None else math.nan
        values.update(self.follower.counts)
        values['delay_max'] = cfg.delay_max
        values['stability_guarantee'] = 'holds' if guarantee else 'does not hold'
        if self.gate is not None:
            values['own_duplicates'] = self.gate.own_duplicates
            values['repeated_answers'] = self.repeated_answers
            if isinstance(self.leader_in, DirectInput):
                values['leader_duplicates'] = self.leader_in.duplicates
        if self.relative is not None:
            values['target_lost_reason'] = self.law.lost or 'none'
        if up is not None:
            r = up.report
            values['upstream_status'] = r.status if r is not None else 'none'
            stopped = cmd.status == UPSTREAM_STOPPED
            values['upstream_root'] = r.root if stopped else 'none'
            values['upstream_root_status'] = r.root_status if stopped else 'none'
            values.update(up.counts)
        elif self.upstream_ignored is not None:
            values['upstream_ignored'] = self.upstream_ignored
        text = 'tracking' if cmd.status == 'ok' else 'stopped: ' + WHY[cmd.status]
        if cmd.status == UPSTREAM_STOPPED:
            text = 'stopped: ' + upstream_text(up.report)
        if cmd.status == TARGET_LOST:
            text += ': ' + REASON_TEXT.get(self.law.lost, self.law.lost)
        if not guarantee:
            text += (f'; stability guarantee does not hold: delay {cmd.delay:.3f} s > '
                     f'delay_max {cfg.delay_max} s')
        self.pub_form.publish(self.diag.update(cmd.t, level, text, values))
        now = time.monotonic()
        if now >= self.next_output:
            self.publish_outputs(cmd, now)

    def log_upstream_resumed(self):
        """Say why the upstream stop ended: the leader's report, or its silence."""
        up = self.follower.upstream
        r = up.report
        why = ('its reports are silent: following its odometry alone' if up.silent
               else f'it reports {r.status}')
        self.get_logger().info(f'leader {r.source} no longer stopped for lost data ({why}): '
                               'resuming')

    def log_spike(self, delay, delay_max, every=10.0):
        """Warn that a delay spike began: at most once per ``every`` s of wall time."""
        n = self.follower.counts['delay_spikes']
        now = time.monotonic()
        if now < self.next_spike_log:
            return
        more = n - self.logged_spikes - 1
        self.get_logger().warning(
            f'delay {delay:.3f} s > delay_max {delay_max} s: the stability guarantee the gains '
            f'were chosen for does not hold (delay spike {n}'
            + (f'; {more} more since the last message' if more > 0 else '') + ')')
        self.next_spike_log, self.logged_spikes = now + every, n

    # -- monitoring (rate-limited, wall clock) -----------------------------------
    def setup_monitoring(self, values):
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension
        from visualization_msgs.msg import Marker, MarkerArray
        periods = ('values_period', 'diagnostics_period', 'markers_period', 'tf_period')
        self.every = {k: Every(values[k]) for k in periods}
        self.next_output = -math.inf
        self.values_msg = Float64MultiArray()
        self.values_msg.layout.dim = [MultiArrayDimension(
            label=','.join(VALUE_NAMES), size=len(VALUE_NAMES), stride=len(VALUE_NAMES))]
        self.pub_values = self.create_publisher(Float64MultiArray, 'formation/values', 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.markers = MarkerArray()
        slot, link = Marker(), Marker()
        for i, (m, kind) in enumerate(((slot, Marker.SPHERE), (link, Marker.LINE_STRIP))):
            m.ns, m.id, m.type, m.action = self.get_fully_qualified_name(), i, kind, Marker.ADD
            m.pose.orientation.w = 1.0
            m.color.a = 1.0
        slot.scale.x = slot.scale.y = slot.scale.z = 0.3          # [m]
        slot.color.g = 1.0
        link.scale.x = 0.05                                        # [m] line width
        link.color.b = 1.0
        link.points = [type(slot.pose.position)(), type(slot.pose.position)()]
        self.markers.markers = [slot, link]
        self.pub_markers = self.create_publisher(MarkerArray, '/formation_markers', 10)
        self.tf = self.pub_tf = None
        try:
            from geometry_msgs.msg import TransformStamped
            from tf2_msgs.msg import TFMessage
        except ImportError:         # tf2_msgs is not on PyPI: no TF in a venv
            self.get_logger().debug('tf2_msgs not importable: no TF')
        else:
            self.tf = TFMessage(transforms=[TransformStamped()])
            self.pub_tf = self.create_publisher(TFMessage, '/tf', 10)
        self.set_frames(values['frame_prefix'])

    def set_frames(self, param):
        prefix = frame_prefix(param, self.get_namespace())
        self.odom_frame, self.base_frame = prefix + 'odom', prefix + 'base_link'
        for m in self.markers.markers:
            m.header.frame_id = self.get_parameter('markers_frame').value
        if self.tf is not None:
            tr = self.tf.transforms[0]
            tr.header.frame_id, tr.child_frame_id = self.odom_frame, self.base_frame

    def publish_outputs(self, cmd, now):
        """Publish every monitoring output whose period is over; schedule the next check."""
        e = self.every
        cfg = self.follower.cfg
        if e['values_period'].due(now):
            self.values_msg.data = values_vector(cmd, cfg.rho_d, cfg.alpha_d)
            self.pub_values.publish(self.values_msg)
        if e['diagnostics_period'].due(now):
            self.pub_diag.publish(self.diag.msg)
        own = self.follower.history.newest
        lead = self.follower.leader
        if e['markers_period'].due(now) and own is not None and lead is not None:
            slot, link = self.markers.markers
            slot.pose.position.x, slot.pose.position.y = desired_position(
                lead, own.theta, cfg.rho_d, cfg.alpha_d)
            a, b = link.points
            a.x, a.y, b.x, b.y = float(lead.x), float(lead.y), float(own.x), float(own.y)
            for m in self.markers.markers:
                m.header.stamp = self.diag.msg.header.stamp
            self.pub_markers.publish(self.markers)
        if self.tf is not None and e['tf_period'].due(now) and own is not None:
            tr = self.tf.transforms[0]
            tr.header.stamp = self.diag.msg.header.stamp
            t = tr.transform
            t.translation.x, t.translation.y = float(own.x), float(own.y)
            t.rotation.z, t.rotation.w = math.sin(own.theta / 2.0), math.cos(own.theta / 2.0)
            self.pub_tf.publish(self.tf)
        self.next_output = min(ev.next for k, ev in e.items()
                               if k != 'tf_period' or self.tf is not None)

    def close(self):
        c = dict(self.follower.counts)
        if self.follower.upstream is not None:
            c.update(self.follower.upstream.counts)
        elif self.upstream_ignored is not None:
            c['upstream_ignored'] = self.upstream_ignored
        self.get_logger().info('counts: ' + ', '.join(f'{k}={v}' for k, v in c.items()))


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [FollowerNode(**node_options(argv))]


def main(args=None):
    return run(FollowerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
