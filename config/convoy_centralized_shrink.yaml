# Alg. 2 (5.5.1), static target, radius shrinking at 0.5 m/s.
# Offline only: `merlin scenario convoy_centralized_shrink --offline [--agents N] [--seed S] [--json]`
# runs merlin_convoy.offline's 'centralized_shrink' case (docs/convoy.md gives its numbers and the
# parameters the text leaves open).  The decentralized scenarios (convoy_decentralized,
# convoy_experiment) run as nodes too.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Alg. 2 (5.5.1), static target, radius shrinking at 0.5 m/s"
    offline_case: centralized_shrink
    agents: 5
    seed: 0
