# Alg. 2 (5.5.1), target moving at (2, 2) m/s.
# Offline only: `merlin scenario convoy_centralized_moving --offline [--agents N] [--seed S] [--json]`
# runs merlin_convoy.offline's 'centralized_moving' case (docs/convoy.md gives its numbers and the
# parameters the text leaves open).  The decentralized scenarios (convoy_decentralized,
# convoy_experiment) run as nodes too.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Alg. 2 (5.5.1), target moving at (2, 2) m/s"
    offline_case: centralized_moving
    agents: 5
    seed: 0
