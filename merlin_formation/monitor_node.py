"""``monitor``: a live table of every follower's formation errors and delay.

Watches ``/<robot>/odom`` of every robot and ``/<follower>/formation``.
The formation errors in the table are the *true* ones, (3.1) between the
leader's and the follower's odometry at the same stamp (what Table 3.1
reports), not the follower's own delayed view; the delay column is what the
follower measured from the stamps.  At exit it writes the summary (mean +-
std of rho and alpha after ``settle_time``) to ``summary_file`` as JSON.

    ros2 run merlin monitor --ros-args -p robots:=[merlin1,merlin2,merlin3] \\
        -p links:=[merlin1>merlin2,merlin1>merlin3]
"""
import json
import math
import os
import sys

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node

from merlin.ros_util import (StartupError, declare_table, diag_values, odom_to_state,
                             refuse_live_changes, run)
from merlin_formation import params as P
from merlin_formation.history import StateHistory
from merlin_formation.model import formation_outputs
from merlin_formation.summary import format_table, summarize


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

    def __init__(self):
        super().__init__('monitor')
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
        self.leader_of = {f: lead for lead, f in self.links}
        self.followers_of = {}
        for lead, f in self.links:
            self.followers_of.setdefault(lead, []).append(f)
        for r in values['robots']:
            self.create_subscription(Odometry, f'/{r}/odom', lambda m, r=r: self.on_odom(r, m), 50)
        for _, f in self.links:
            self.create_subscription(DiagnosticArray, f'/{f}/formation',
                                     lambda m, f=f: self.on_formation(f, m), 10)
        self.t = 0.0
        refuse_live_changes(self, 'monitor')
        if values['period'] > 0.0:
            self.create_timer(values['period'], self.print_table)

    def on_odom(self, robot, msg):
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
        if self.duration and not self.final and s.t >= self.duration - 1e-9 and all(
                h.newest is not None and h.newest.t >= self.duration - 1e-9
                for h in self.hist.values()):
            self.final = True
            self.write_summary()       # complete: the runner waits for this file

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
        if msg.status:
            self.view[f] = diag_values(msg.status[0])

    def print_table(self):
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
        out = {}
        for _, f in self.links:
            ts, rho, alpha = self.series[f]
            view = self.view[f]
            s = summarize(ts, rho, alpha, self.settle, view.get('rho_d', math.nan),
                          view.get('alpha_d', math.nan))
            s['counts'] = {k: v for k, v in view.items() if isinstance(v, float)
                           and k.endswith(('received', 'dropped_old', 'steps', 'over_delay_max'))}
            out[f] = s
        return {'followers': out, 'settle_time': self.settle, 'duration': self.t}

    def write_summary(self):
        s = self.summary()
        if self.summary_file:
            tmp = self.summary_file + '.tmp'
            with open(tmp, 'w') as fh:
                json.dump(s, fh, indent=2)
            os.replace(tmp, self.summary_file)      # readers never see half a file
        return s

    def close(self):
        s = self.write_summary()
        sys.stdout.write(format_table(s['followers'], self.settle) + '\n')


def main(args=None):
    return run(MonitorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
