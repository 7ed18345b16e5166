"""
Camera measurement model of Sec. 3.7.3: the target's relative pose, late and noisy.

In the outdoor experiment (Sec. 3.7.3) a camera system on the follower
estimated the target's pose relative to the follower, and the estimate
reached the controller 0.4-0.6 s after the frame was captured.  This module
produces such frames from the simulator's ground truth (the odometry of the
target and of the follower at the capture time), with no ROS; the ``camera``
node and the offline simulator run the same :class:`Camera`.

Measurement model, for the true outputs ``(rho, alpha, phi)`` of Eq. (3.1)
between target and follower at the capture time ``t_c``:

* **visibility** (on the true pose): the target is seen when
  ``|alpha| <= fov / 2`` and ``range_min <= rho <= range_max``; otherwise the
  frame says *no target* and why (``out_of_fov``, ``out_of_range``);
* **dropout**: with probability ``dropout`` a frame is lost altogether (no
  message), as when detection fails;
* **noise**: ``rho_m = rho + n_rho``, ``alpha_m = alpha + n_alpha``, relative
  heading ``psi_m = wrap(theta_L - theta_F + n_psi)``, each ``n`` normal with
  std ``noise_rho`` [m], ``noise_alpha`` [rad], ``noise_yaw`` [rad]; the
  frame holds the target's position in the follower's base frame,
  ``x = rho_m cos(alpha_m)``, ``y = rho_m sin(alpha_m)``, and ``psi_m``;
* **processing delay**: drawn uniformly in ``[delay_min, delay_max]`` per
  frame and rounded up to ``N * Ts`` (rule 1 of 3.7); the frame keeps its
  capture stamp (rule 4), so the receiver measures the delay.

The seeded stream: one ``random.Random(seed)``; every step, whatever is
visible, draws exactly five numbers in this order: dropout ``u``, delay,
``n_rho``, ``n_alpha``, ``n_psi``.  So the draws of step ``k`` depend only on
``(seed, k)``, and the node and the offline simulator get the same frames.
"""
from dataclasses import dataclass
import heapq
import math
import random
from typing import NamedTuple, Tuple

from merlin_formation.delay import round_up_to_period
from merlin_formation.model import finite_errors, formation_outputs, wrap

#: Why a frame holds no target.
NO_TARGET_REASONS = ('out_of_fov', 'out_of_range')
#: Draws per step of the seeded stream (dropout, delay, n_rho, n_alpha, n_psi).
DRAWS_PER_STEP = 5


@dataclass(frozen=True)
class CameraConfig:
    """
    Parameters of one simulated camera (all from the ``camera`` node's table).

    Lengths in m, angles in rad, times in s.  ``fov`` is the whole horizontal
    field of view, centred on the follower's heading.
    """

    delay_min: float = 0.4
    delay_max: float = 0.6
    ts: float = 0.1
    noise_rho: float = 0.0
    noise_alpha: float = 0.0
    noise_yaw: float = 0.0
    fov: float = math.radians(70.0)
    range_min: float = 0.3
    range_max: float = 5.0
    dropout: float = 0.0
    seed: int = 0

    def __post_init__(self):
        errors = validate_camera(self)
        if errors:
            raise ValueError('; '.join(errors))

    @property
    def effective_max(self):
        """Largest delay after rule 1's rounding up to ``N * ts`` [s]."""
        return round_up_to_period(self.delay_max, self.ts)


def validate_camera(cfg):
    """Return error strings (empty = valid), each naming the value and its bound."""
    errors = finite_errors(cfg, ('delay_min', 'delay_max', 'ts', 'noise_rho', 'noise_alpha',
                                 'noise_yaw', 'fov', 'range_min', 'range_max', 'dropout'))
    if errors:
        return errors
    if cfg.ts <= 0.0:
        errors.append(f'ts = {cfg.ts} s must be > 0')
    if cfg.delay_min <= 0.0:
        errors.append(f'delay_min = {cfg.delay_min} s must be > 0 (processing takes time; '
                      'rule 1 makes every delay at least one period)')
    if cfg.delay_max < cfg.delay_min:
        errors.append(f'delay_max = {cfg.delay_max} s must be >= delay_min = {cfg.delay_min} s')
    for name in ('noise_rho', 'noise_alpha', 'noise_yaw'):
        if getattr(cfg, name) < 0.0:
            errors.append(f'{name} = {getattr(cfg, name)} must be >= 0')
    if not 0.0 < cfg.fov <= 2.0 * math.pi:
        errors.append(f'fov = {cfg.fov} rad must lie in (0, 2 pi]')
    if cfg.range_min < 0.0:
        errors.append(f'range_min = {cfg.range_min} m must be >= 0')
    if cfg.range_max <= cfg.range_min:
        errors.append(f'range_max = {cfg.range_max} m must be > range_min = '
                      f'{cfg.range_min} m')
    if not 0.0 <= cfg.dropout < 1.0:
        errors.append(f'dropout = {cfg.dropout} must lie in [0, 1)')
    if cfg.seed < 0:
        errors.append(f'seed = {cfg.seed} must be >= 0')
    return errors


class Frame(NamedTuple):
    """
    One camera result, stamped with its capture time.

    ``x, y`` [m] and ``yaw`` [rad] are the target's pose in the follower's
    base frame (rear-axle mid-point, x forward); ``cov`` is the 3x3
    covariance of ``(x, y, yaw)`` as a row-major 9-tuple; ``v``, ``omega``
    the target's own odometry twist at ``t_c`` (no noise: what the node
    publishes on ``target/twist`` with ``publish_twist``).  A frame without
    the target has ``reason`` in :data:`NO_TARGET_REASONS` and NaN pose.
    """

    t: float                      # capture stamp [s]
    release: float                # capture + processing delay [s]
    reason: str = ''              # '' = the target was detected
    x: float = math.nan           # [m]
    y: float = math.nan           # [m]
    yaw: float = math.nan         # [rad] theta_L - theta_F
    cov: Tuple[float, ...] = (math.nan,) * 9
    v: float = math.nan           # the target's odometry speed at t_c [m/s] (target/twist)
    omega: float = math.nan       # and yaw rate [rad/s]

    @property
    def detected(self):
        return not self.reason

    @property
    def delay(self):
        return self.release - self.t


def visibility(cfg, rho, alpha):
    """Return ``''`` when a target at ``(rho, alpha)`` [m, rad] is seen, else why not."""
    if abs(alpha) > 0.5 * cfg.fov:
        return 'out_of_fov'
    if not cfg.range_min <= rho <= cfg.range_max:
        return 'out_of_range'
    return ''


def polar_covariance(rho, alpha, s_rho, s_alpha, s_yaw):
    """
    Covariance of ``(x, y, yaw)`` from the polar noise, to first order.

    ``Sigma_xy = J diag(s_rho^2, s_alpha^2) J^T`` with the Jacobian
    ``J = [[cos a, -rho sin a], [sin a, rho cos a]]`` of ``(x, y)`` in
    ``(rho, alpha)``; the heading noise is independent.  Row-major 9-tuple.
    """
    c, s = math.cos(alpha), math.sin(alpha)
    vr, va = s_rho * s_rho, (rho * s_alpha) ** 2
    xx = c * c * vr + s * s * va                 # [m^2]
    yy = s * s * vr + c * c * va                 # [m^2]
    xy = c * s * (vr - va)                       # [m^2]
    return (xx, xy, 0.0, xy, yy, 0.0, 0.0, 0.0, s_yaw * s_yaw)


class Camera:
    """
    A simulated camera: :meth:`capture` every step, :meth:`pop_due` what is processed.

    Frames are released in release-time order (ties in capture order); each
    keeps its capture stamp.  :attr:`counts` accounts for every capture.
    """

    def __init__(self, cfg):
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self._heap = []
        self._n = 0
        self.counts = {'captured': 0, 'detected': 0, 'out_of_fov': 0, 'out_of_range': 0,
                       'dropped': 0, 'released': 0}

    def __len__(self):
        return len(self._heap)

    def draws(self):
        """Draw the step's five numbers, in the fixed order of the module docstring."""
        r = self.rng
        return (r.random(), r.uniform(self.cfg.delay_min, self.cfg.delay_max),
                r.gauss(0.0, 1.0), r.gauss(0.0, 1.0), r.gauss(0.0, 1.0))

    def capture(self, t, target, follower):
        """
        Capture a frame at ``t`` [s] of ``target`` seen from ``follower`` (poses at ``t``).

        Returns the queued :class:`Frame`, or ``None`` for a dropout.
        """
        cfg = self.cfg
        u, d_raw, n_rho, n_alpha, n_yaw = self.draws()
        self.counts['captured'] += 1
        if u < cfg.dropout:
            self.counts['dropped'] += 1
            return None
        release = t + round_up_to_period(d_raw, cfg.ts)              # rule 1 [s]
        rho, alpha, _ = formation_outputs(target, follower)          # Eq. (3.1), truth
        why = visibility(cfg, rho, alpha)
        if why:
            self.counts[why] += 1
            frame = Frame(t, release, why)
        else:
            self.counts['detected'] += 1
            rho_m = rho + cfg.noise_rho * n_rho                       # [m]
            alpha_m = alpha + cfg.noise_alpha * n_alpha               # [rad]
            yaw_m = wrap(target.theta - follower.theta + cfg.noise_yaw * n_yaw)   # [rad]
            frame = Frame(t, release, '', rho_m * math.cos(alpha_m), rho_m * math.sin(alpha_m),
                          yaw_m, polar_covariance(rho_m, alpha_m, cfg.noise_rho,
                                                  cfg.noise_alpha, cfg.noise_yaw),
                          target.v, target.omega)
        self._n += 1
        heapq.heappush(self._heap, (release, self._n, frame))
        return frame

    def pop_due(self, now):
        """Every frame with release time ``<= now`` [s], oldest release first."""
        out = []
        heap = self._heap
        while heap and heap[0][0] <= now + 1e-9:
            out.append(heapq.heappop(heap)[2])
        self.counts['released'] += len(out)
        return out
