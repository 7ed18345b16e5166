"""
Circular convoy protection of a moving target (dissertation Ch. 5), and Ch. 4 readiness.

Pure library (numpy/scipy, no rclpy):

* :mod:`merlin_convoy.kuramoto`: cycle incidence matrix (5.3), ring Kuramoto
  (5.5), cosine-Kuramoto deployment (5.7) with its Lyapunov function (5.8)
  (Thm 5.1), joining of new agents (Fig. 5.5);
* :mod:`merlin_convoy.model`: target and radius schedules ``f_c(t)``,
  ``f_r(t)``, the convoy dynamics (5.15) and the closed-form arcs (5.19);
* :mod:`merlin_convoy.centralized`: the locker-room strategy (Alg. 2): law
  (5.16)-(5.18) with ``gamma = [k_d, k_p, K, u0]``, costs (5.29a)-(5.34),
  ``dJ/dgamma`` from the costates of Thm 5.2, Armijo steepest descent (5.36);
* :mod:`merlin_convoy.decentralized`: the consensus PMPC (Alg. 3): one
  agent's step from its own pose, its two ring neighbours' last messages and
  the target measurement, set-points (5.19), costs (5.29b)-(5.35), exact
  gradient, consensus (5.37); variants ``balance_cost``, ``consensus``,
  ``target_prediction`` (docs/convoy.md);
* :mod:`merlin_convoy.offline`: the offline convoy simulator
  ``simulate(config) -> Result`` and ``python -m merlin_convoy.offline``;
* :mod:`merlin_convoy.graph`, :mod:`merlin_convoy.readiness`: Ch. 4.

No ``convoy_agent`` or ``target`` node exists yet; see the README's status section.
"""
