"""
Recovery figures of a formation fault run (``merlin scenario --fault``); no rclpy.

Definitions (docs/reliability.md):

re-convergence time
    from a follower's restart until its *true* formation errors (3.1),
    computed from the recorded odometry of both robots at equal stamps, stay
    within ``|rho - rho_d| < rho_tol`` and ``|alpha - alpha_d| < alpha_tol``
    to the end of the run;
stop time
    from a fault until the follower's first zero-speed command (its own,
    not a watchdog's), with the status it reported at that step;
resume time
    from the restart until its first non-zero command after that stop.
"""
from merlin.sim.faults import first_moving, first_stop, settled_since, wrap
from merlin_formation.record import formation_series, read_commands, read_odometry, read_status
import numpy as np

RHO_TOL = 0.05        # [m]
ALPHA_TOL = 0.05      # [rad]


def formation_errors(bag, scn):
    """``{follower: (t, rho - rho_d, alpha - alpha_d)}``: true errors (3.1) from the recording."""
    odom = read_odometry(bag, scn.robots)
    series = formation_series(odom, [(lk.leader, lk.follower) for lk in scn.links])
    out = {}
    for f, (t, rho, alpha) in series.items():
        c = scn.followers[f]
        out[f] = (t, rho - c.rho_d, wrap(alpha - c.alpha_d))
    return out


def reconvergence(errors, start, rho_tol=RHO_TOL, alpha_tol=ALPHA_TOL):
    """
    Seconds from ``start`` until the errors stay within the tolerances to the end.

    Parameters
    ----------
    errors : tuple of arrays
        ``(t, e_rho, e_alpha)`` of one follower (:func:`formation_errors`).
    start : float
        The restart [s of sim time].
    rho_tol, alpha_tol : float
        The bounds [m], [rad].

    Returns
    -------
    float or None
        ``None`` when the follower is out of bounds at the end.

    """
    t, e_rho, e_alpha = errors
    ok = (np.abs(e_rho) < rho_tol) & (np.abs(e_alpha) < alpha_tol)
    t_ok = settled_since(t, ok, start)
    return None if t_ok is None else t_ok - start


def stops(bag, followers, t_fault, t_back=None):
    """
    Each follower's stop after ``t_fault`` and its resume after ``t_back`` [s].

    Returns
    -------
    dict
        ``{follower: {'stop_after': s or None, 'status': str, 'resume_after': s or None}}``;
        ``stop_after`` is from ``t_fault`` to the first zero-speed command of
        the follower itself (watchdog stops excluded), ``status`` what it
        reported at that step, ``resume_after`` from ``t_back`` to its first
        moving command after the stop.

    """
    cmds = read_commands(bag, followers)
    status = read_status(bag, followers)
    out = {}
    for f in followers:
        c = cmds[f][cmds[f][:, 3] == 0.0]
        t_stop = first_stop(c[:, 0], c[:, 1], t_fault)
        said = '' if t_stop is None else next(
            (s for t, s in status[f] if abs(t - t_stop) < 1e-6), '')
        resume = None
        if t_back is not None and t_stop is not None:
            t_move = first_moving(c[:, 0], c[:, 1], max(t_back, t_stop))
            resume = None if t_move is None else t_move - t_back
        out[f] = {'stop_after': None if t_stop is None else t_stop - t_fault, 'status': said,
                  'resume_after': resume}
    return out


def after_settling(errors, settle_time):
    """``(max |rho - rho_d| [m], max |alpha - alpha_d| [rad])`` from ``settle_time`` on."""
    t, e_rho, e_alpha = errors
    sel = t >= settle_time - 1e-9
    return float(np.abs(e_rho[sel]).max()), float(np.abs(e_alpha[sel]).max())


def with_loss(text, loss):
    """
    Return the text of ``config/leader_link_loss.yaml`` with ``loss`` on its lossy links.

    Raises
    ------
    ValueError
        When ``text`` has no ``loss:`` entry to change.

    """
    import re
    out, n = re.subn(r'loss: [0-9.]+', f'loss: {float(loss)!r}', text)
    if not n:
        raise ValueError('the scenario text has no "loss:" entry to set')
    return out
