"""Figures like 3.12-3.15: the paths, and rho and alpha over time (matplotlib, Agg)."""
import math

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402


def plot_formation(path, title, paths, series, desired, settle_time=None):
    """
    Write a PNG with the robots' paths and each follower's rho(t), alpha(t).

    Parameters
    ----------
    path : str or Path
        Output PNG.
    title : str
        The figure's title.
    paths : dict
        ``{robot: (x, y)}`` arrays [m].
    series : dict
        ``{follower: (t, rho, alpha)}`` arrays [s, m, rad].
    desired : dict
        ``{follower: (rho_d, alpha_d)}`` [m, rad].
    settle_time : float, optional
        Time [s] marked by a dashed vertical line on the rho and alpha plots.

    """
    fig = plt.figure(figsize=(12, 7.5))
    ax_xy = fig.add_subplot(1, 2, 1)
    ax_r = fig.add_subplot(2, 2, 2)
    ax_a = fig.add_subplot(2, 2, 4, sharex=ax_r)
    colors = {name: f'C{i % 10}' for i, name in enumerate(list(paths) + [
        n for n in series if n not in paths])}
    for name, (x, y) in paths.items():
        line, = ax_xy.plot(x, y, lw=1.2, label=name, color=colors[name])
        if len(x):
            ax_xy.plot(x[0], y[0], 'o', color=line.get_color(), ms=4)
            ax_xy.plot(x[-1], y[-1], '>', color=line.get_color(), ms=6)
    ax_xy.set_aspect('equal', 'datalim')
    ax_xy.set_xlabel('x [m]')
    ax_xy.set_ylabel('y [m]')
    ax_xy.set_title('paths (o start, > end)')
    ax_xy.legend(fontsize=8)
    ax_xy.grid(alpha=0.3)
    for name, (t, rho, alpha) in series.items():
        line, = ax_r.plot(t, rho, lw=1.0, label=name, color=colors[name])
        ax_a.plot(t, [math.degrees(a) for a in alpha], lw=1.0, color=line.get_color())
        rho_d, alpha_d = desired[name]
        ax_r.axhline(rho_d, color=line.get_color(), ls=':', lw=0.8)
        ax_a.axhline(math.degrees(alpha_d), color=line.get_color(), ls=':', lw=0.8)
    for ax in (ax_r, ax_a):
        if settle_time is not None:
            ax.axvline(settle_time, color='k', lw=0.6, ls='--')
        ax.grid(alpha=0.3)
    ax_r.set_ylabel('rho [m]')
    ax_r.legend(fontsize=8)
    ax_a.set_ylabel('alpha [deg]')
    ax_a.set_xlabel('t [s]  (dotted: desired; dashed: settling time)')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
