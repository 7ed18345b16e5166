r"""
``monitor``: a live table of every follower's formation errors and delay.

Watches ``/<robot>/odom`` of every robot and ``/<follower>/formation``.
The formation errors in the table are the *true* ones, (3.1) between the
leader's and the follower's odometry at the same stamp (what Table 3.1
reports), not the follower's own delayed view; the delay column is what the
follower measured from the stamps.  At exit it writes the summary (mean +-
std of rho and alpha after ``settle_time``) to ``summary_file`` as JSON.

    ros2 run merlin monitor --ros-args -p robots:=[merlin1,merlin2,merlin3] \
        -p links:=[merlin1>merlin2,merlin1>merlin3]
"""
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray
from merlin.ros_util import (declare_table, diag_values, lockstep_qos, node_options,
                             odom_to_state, refuse_live_changes, run, SimTimeCheck, stamp_to_sec,
                             StartupError)
from merlin.sim.lockstep import OBSERVED_TOPIC, ObserverProgress, stamp_ns
from merlin.sim.scenario import write_summary
from merlin_formation import params as P
from merlin_formation.history import StateHistory
from merlin_formation.model import formation_outputs
from merlin_formation.summary import format_table, summarize
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Header


def parse_links(robots, links):
    """``['a>b', ...]`` -> ``[(a, b), ...]``; ``ValueError`` naming a bad entry."""
    out = []
    for text in links:
        if not text:
            continue
        lead, sep, fol = text.partition('>')
        lead, fol = lead.strip(), fol.strip()
        if not sep or lead not in robots or fol not in robots:
            raise ValueError(f"links entry '{text}' must be 'leader>follower' with both in "
                             f'robots {list(robots)}')
        out.append((lead, fol))
    return out


class MonitorNode(Node):

    def __init__(self, **kw):
        super().__init__('monitor', **kw)
        values = declare_table(self, P.MONITOR)
        try:
            errors = P.check_ranges(P.MONITOR, values)
            if errors:
                raise ValueError('; '.join(errors))
            self.links = parse_links(values['robots'], values['links'])
        except ValueError as exc:
            raise StartupError(f'monitor: {exc}') from None
        self.settle = values['settle_time']
        self.summary_file = values['summary_file']
        self.duration = values['duration']
        self.final = False         # every robot's odometry reached duration: summary written
        self.hist = {r: StateHistory(5.0) for r in values['robots']}
        self.series = {f: ([], [], []) for _, f in self.links}      # t, rho, alpha
        self.view = {f: {} for _, f in self.links}                  # last formation values
        self.view_t = {f: -1.0 for _, f in self.links}              # and its stamp [s]
        self.leader_of = {f: lead for lead, f in self.links}
        self.followers_of = {}
        for lead, f in self.links:
            self.followers_of.setdefault(lead, []).append(f)
        self.raw_view = {}                                          # parsed when needed
        # lockstep: the sim's odometry and the followers' reports are transient local, so that
        # this node, whose readers may match after the first steps, gets every step (as the
        # convoy monitor; docs/lockstep.md, invariant 5)
        qos = lockstep_qos() if values['lockstep'] else 50
        for r in values['robots']:
            self.create_subscription(Odometry, f'/{r}/odom', lambda m, r=r: self.on_odom(r, m),
                                     qos)
        for _, f in self.links:
            self.create_subscription(DiagnosticArray, f'/{f}/formation',
                                     lambda m, f=f: self.on_formation(f, m), qos)
        # lockstep: say how far every stream has been processed, so that the sim never
        # runs so far ahead that a queue overflows (docs/lockstep.md)
        self.progress = None
        if values['lockstep']:
            self.progress = ObserverProgress(
                [f'/{r}/odom' for r in values['robots']]
                + [f'/{f}/formation' for _, f in self.links], values['ts'])
            self.observed = Header(frame_id=self.get_fully_qualified_name())
            self.observed_pub = self.create_publisher(Header, OBSERVED_TOPIC, 50)
        self.t = 0.0
        refuse_live_changes(self, 'monitor')
        self.sim_time_check = SimTimeCheck(self)     # its table period is on the node clock
        if values['period'] > 0.0:
            self.create_timer(values['period'], self.print_table)

    def observe(self, stream, stamp):
        if self.progress is not None:
            p = self.progress.on_stamp(stream, stamp_ns(stamp))
            if p is not None:
                self.observed.stamp.sec, self.observed.stamp.nanosec = divmod(p, 1_000_000_000)
                self.observed_pub.publish(self.observed)

    def on_odom(self, robot, msg):
        self.observe(f'/{robot}/odom', msg.header.stamp)
        s = odom_to_state(msg)
        self.t = max(self.t, s.t)
        self.hist[robot].append(s)
        if robot in self.leader_of:
            self._sample(robot, s)
        for f in self.followers_of.get(robot, []):
            # the follower's odometry of this stamp may have come first
            fs = self.hist[f].at(s.t)
            if fs is not None:
                self._sample(f, fs)
        self.check_final()

    def check_final(self):
        """
        Write the summary once the last step's odometry and formation reports are in.

        That is, every robot's odometry and every follower's formation report
        of the last step (the runner waits for this file).
        """
        end = self.duration - 1e-9
        # a follower silent for 2 s of sim time at the end (stopped, or dropped from the
        # lockstep) is not waited for; a live one reports every step
        if not self.duration or self.final or not all(
                h.newest is not None and h.newest.t >= end for h in self.hist.values()) \
                or not all(t >= end or t < end - 2.0 for t in self.view_t.values()):
            return
        self.final = True
        self.write_summary()

    def _sample(self, f, fs):
        ts, rho, alpha = self.series[f]
        if ts and ts[-1] >= fs.t:
            return
        ls = self.hist[self.leader_of[f]].at(fs.t)
        if ls is None:
            return
        r, a, _ = formation_outputs(ls, fs)   # Eq. (3.1), true outputs
        ts.append(fs.t)
        rho.append(r)
        alpha.append(a)

    def on_formation(self, f, msg):
        self.observe(f'/{f}/formation', msg.header.stamp)
        if msg.status:
            self.raw_view[f] = msg.status[0]          # parsed only when shown (cheap per step)
            self.view_t[f] = stamp_to_sec(msg.header.stamp)
            self.check_final()

    def views(self):
        for f, st in self.raw_view.items():
            self.view[f] = diag_values(st)
        self.raw_view = {}
        return self.view

    def print_table(self):
        self.views()
        lines = [f't = {self.t:8.2f} s   {"follower":<10} {"rho":>8} {"e_rho":>8} '
                 f'{"alpha":>8} {"e_alpha":>8} {"delay":>6}  status']
        for lead, f in self.links:
            ts, rho, alpha = self.series[f]
            view = self.view[f]
            if not ts:
                lines.append(f'{"":15}{f:<10} (no data yet)')
                continue
            rd, ad = view.get('rho_d', math.nan), view.get('alpha_d', math.nan)
            lines.append(f'{"":15}{f:<10} {rho[-1]:8.3f} {rho[-1] - rd:+8.3f} '
                         f'{math.degrees(alpha[-1]):8.2f} {math.degrees(alpha[-1] - ad):+8.2f} '
                         f'{view.get("delay", math.nan):6.2f}  {view.get("status", "?")}')
        sys.stdout.write('\n'.join(lines) + '\n')
        sys.stdout.flush()

    def summary(self):
        self.views()
        out = {}
        for _, f in self.links:
            ts, rho, alpha = self.series[f]
            view = self.view[f]
            s = summarize(ts, rho, alpha, self.settle, view.get('rho_d', math.nan),
                          view.get('alpha_d', math.nan))
            s['counts'] = {k: v for k, v in view.items() if isinstance(v, float)
                           and k.endswith(('received', 'dropped_old', 'steps', 'over_delay_max',
                                           'duplicates'))}
            out[f] = s
        return {'followers': out, 'settle_time': self.settle, 'duration': self.t}

    def write_summary(self):
        s = self.summary()
        if self.summary_file:
            write_summary(self.summary_file, s)
        return s

    def close(self):
        s = self.write_summary()
        sys.stdout.write(format_table(s['followers'], self.settle) + '\n')


def compose(argv):
    """Create the node for ``merlin compose``, with its own arguments ``argv``."""
    return [MonitorNode(**node_options(argv))]


def main(args=None):
    return run(MonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
