"""
Figures like 3.7-3.11 for ``merlin tune --plot DIR`` (matplotlib, Agg).

Every function writes one PNG and returns its path; the chosen point (the
gains or the formation being analysed) is marked with a red star.  All
numbers come from :mod:`merlin_formation.stability`.
"""
import math
import os

import matplotlib

matplotlib.use('Agg')
from matplotlib.colors import LogNorm  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from merlin_formation import gains  # noqa: E402
from merlin_formation import stability as S  # noqa: E402
import numpy as np  # noqa: E402

_E2 = math.exp(-2.0)
_STAR = {'marker': '*', 'color': 'red', 'ms': 14, 'mec': 'k', 'zorder': 5, 'ls': 'none'}


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_p_chart(path, T, k):
    """
    Fig. 3.7: P-type stability chart in the ``(T, k)`` plane, Eq. (3.15) and curves (3.16)-(3.17).

    The crossing curves are ``k T = pi/2 + 2 pi m`` (roots ``+-ik`` on the
    imaginary axis); below the first one all roots are in C-.
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    t_max = 2.5 * T
    t = np.linspace(t_max / 400, t_max, 400)
    k_top = max(3.0 * k, 2.0 * math.pi / T)
    ax.fill_between(t, 0, np.minimum(gains.p_bound() / t, k_top), color='tab:green', alpha=0.25,
                    label='stable: 0 < kT < pi/2 (3.15)')
    for m in range(4):
        ax.plot(t, (math.pi / 2 + 2 * math.pi * m) / t, lw=1.2,
                label=f'kT = pi/2 + {2 * m}pi' if m else 'kT = pi/2')
    ax.plot([T], [k], **_STAR, label=f'chosen: T = {T:g} s, k = {k:.4g} 1/s')
    ax.set_xlim(0, t_max)
    ax.set_ylim(0, k_top)
    ax.set_xlabel('delay T [s]')
    ax.set_ylabel('k [1/s]')
    ax.set_title('Fig. 3.7: stability chart of (3.13), P-type')
    ax.legend(fontsize=8, loc='upper right')
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_pd_chart(path, kT, d, n=160):
    """
    Fig. 3.8: PD-type chart in the ``(d, kT)`` plane with root counts and curves (3.25).

    Colour: number of roots with ``Re > 0`` (argument principle,
    :func:`merlin_formation.stability.root_count_chart`).
    """
    ds = np.linspace(-1.0, 1.0, n + 2)[1:-1]
    ks = np.linspace(0.0, 4.0, n + 1)[1:]
    counts = S.root_count_chart(ks, ds)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    levels = np.arange(-0.5, counts.max() + 1.5, 2.0)
    cs = ax.contourf(ds, ks, counts.T, levels=levels, cmap='viridis')
    fig.colorbar(cs, ax=ax, label='roots with Re s > 0')
    for m in range(3):
        b = np.linspace(m * math.pi, (m + 1) * math.pi, 300)[1:-1]
        ax.plot(np.cos(b), b * np.sin(b), color='w', lw=1.2,
                ls='-' if m == 0 else '--')  # Eq. (3.25)
    ax.plot([d], [kT], **_STAR, label=f'chosen: d = {d:.4g}, kT = {kT:.4g}')
    ax.set_xlim(-1, 1)
    ax.set_ylim(0, 4)
    ax.set_xlabel('d [-]')
    ax.set_ylabel('kT [-]')
    ax.set_title('Fig. 3.8: stability chart of (3.20); white: curves C_n (3.25)')
    ax.legend(fontsize=8, loc='upper right')
    return _save(fig, path)


def _kT_grid(n, *ds):
    """
    ``n`` gains in ``(0, 2]`` plus the optimum of each ``d`` (the cusp of ``a~``, Thm 3.3).

    Without the optimum a sampled curve misses the minimum (e.g. ``-2`` at
    ``d = -e^-2``, Thm 3.5) by a sizeable amount: ``a~`` has a square-root
    (cube-root at Thm 3.5) cusp there.
    """
    return np.union1d(np.linspace(0.002, 2.0, n), [S.optimal_k(dd)[0] for dd in ds])


def _k_a_panel(ax, d, chosen=None):
    a = np.linspace(-5.0, 0.5, 400)
    ax.plot(S.psi(a, d), a, color='tab:blue', lw=1.5, label='Psi (b = 0)')
    kp, ap, _ = S.phi_curve(d, b_max=3.0 * math.pi, a_range=(-5.0, 0.5), n_b=240, n_a=300)
    ax.plot(kp, ap, '.', color='tab:orange', ms=1.5, label='Phi (b != 0)')
    ks = _kT_grid(120, d)
    ax.plot(ks, S.rightmost_curve(ks, d), 'k--', lw=1.0, label='rightmost a~(k, d)')
    for p in S.intersections(d):
        ax.plot([p.k], [p.a], 'o', mfc='none', mec='k', ms=7)
    ko, ao = S.optimal_k(d)
    ax.plot([ko], [ao], 'o', color='k', ms=5, label=f'optimum k = {ko:.3g}, a = {ao:.3g}')
    if chosen is not None:
        ax.plot([chosen[0]], [chosen[1]], **_STAR, label='chosen')
    ax.set_xlim(-0.1, 2.0)
    ax.set_ylim(-5.0, 0.5)
    ax.set_xlabel('k (= kT)')
    ax.set_ylabel('a = Re z')
    ax.set_title(f'd = {d:.4g}', fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc='lower right')


def plot_k_a_plane(path, kT, d):
    """
    Fig. 3.9: roots of ``g_{k,d}`` in the ``k-a`` plane: Psi, Phi, Lemma 3.2 points.

    Panels for the dissertation's ``d = e^-2, -0.3, -0.1, 0, -e^-2`` and the
    chosen ``d`` with the chosen ``(kT, a~)``.
    """
    fig, axes = plt.subplots(2, 3, figsize=(13, 8))
    for ax, dd in zip(axes.flat, (_E2, -0.3, -0.1, 0.0, -_E2)):
        _k_a_panel(ax, dd)
    a_c = S.rightmost_curve(np.array([kT]), d)[0]
    _k_a_panel(axes.flat[5], d, chosen=(kT, a_c))
    axes.flat[5].set_title(f'chosen d = {d:.4g}, kT = {kT:.4g}', fontsize=9)
    fig.suptitle('Fig. 3.9: zero solutions of g_{k,d} in the k-a plane (circles: Lemma 3.2)')
    return _save(fig, path)


def plot_rightmost(path, kT, d):
    """Fig. 3.10: real part of the rightmost root ``a~(kT, d)`` over ``kT`` (Thm 3.3)."""
    curves = ((0.0, 'd = 0'), (-_E2, 'd = -e^-2'), (-0.3, 'd = -0.3'), (0.3, 'd = 0.3'))
    ks = _kT_grid(200, d, *(dd for dd, _ in curves))
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for dd, lab in curves:
        ax.plot(ks, S.rightmost_curve(ks, dd), lw=1.3, label=lab)
    if all(abs(d - x) > 1e-12 for x, _ in curves):
        ax.plot(ks, S.rightmost_curve(ks, d), 'k--', lw=1.0, label=f'd = {d:.4g}')
    ax.plot([kT], [S.rightmost_curve(np.array([kT]), d)[0]], **_STAR, label='chosen')
    ax.axhline(-2.0, color='grey', lw=0.6, ls=':')
    ax.set_xlabel('kT [-]')
    ax.set_ylabel('T * Re(rightmost root) [-]')
    ax.set_title('Fig. 3.10: real part of the rightmost root')
    ax.set_ylim(-2.5, 0.5)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_attraction(path, M=None, N=None, n_nu=12, M_max=2.0):
    """
    Fig. 3.11: ``T_a(M, N)`` [s] for ``M < 0`` (the map for ``M > 0`` is its mirror).

    ``T_a(M, N) = tau_a(|N/M|) / |M|``, ``tau_a`` from
    :func:`merlin_formation.stability.attraction_delay_normalized` on
    ``n_nu`` ratios, interpolated.  White: ``|N| >= |M|`` (no equilibrium).
    """
    nus = np.linspace(0.0, 0.97, n_nu)
    tau = np.array([S.attraction_delay_normalized(x)[0] for x in nus])
    Ms = np.linspace(-M_max, -M_max / 200, 200)
    Ns = np.linspace(-M_max, M_max, 201)
    MM, NN = np.meshgrid(Ms, Ns)
    ratio = np.abs(NN / MM)
    Ta = np.where(ratio < nus[-1], np.interp(ratio, nus, tau) / np.abs(MM), np.nan)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    pc = ax.pcolormesh(MM, NN, Ta, shading='auto', cmap='viridis',
                       norm=LogNorm(vmin=np.nanmin(Ta), vmax=min(np.nanmax(Ta), 50.0)))
    fig.colorbar(pc, ax=ax, label='T_a [s]')
    if M is not None:
        ax.plot([-abs(M)], [N], **_STAR, label=f'chosen (mirrored): M = {M:.3g}, N = {N:.3g} 1/s')
        ax.legend(fontsize=8, loc='upper left')
    ax.set_xlabel('M [1/s]')
    ax.set_ylabel('N [1/s]')
    ax.set_title('Fig. 3.11: delay bound T_a for global attraction of (3.41)')
    return _save(fig, path)


def gain_figures(directory, T, k, d, k_p=None):
    """
    Write Figs. 3.7-3.10 for the gains ``(k, d)`` and delay ``T`` into ``directory``.

    Fig. 3.7 (P-type) marks ``k_p`` when given (the recommended P gain),
    else ``k``.
    """
    os.makedirs(directory, exist_ok=True)
    j = os.path.join
    return [plot_p_chart(j(directory, 'fig3_7_p_chart.png'), T, k if k_p is None else k_p),
            plot_pd_chart(j(directory, 'fig3_8_pd_chart.png'), k * T, d),
            plot_k_a_plane(j(directory, 'fig3_9_k_a_plane.png'), k * T, d),
            plot_rightmost(j(directory, 'fig3_10_rightmost_root.png'), k * T, d)]


def internal_figures(directory, M, N):
    """Write Fig. 3.11 with the formation's ``(M, N)`` into ``directory``."""
    os.makedirs(directory, exist_ok=True)
    return [plot_attraction(os.path.join(directory, 'fig3_11_attraction.png'), M, N)]
