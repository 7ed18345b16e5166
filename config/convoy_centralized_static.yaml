# Alg. 2 (5.5.1), static target: gamma* from the text's gamma_0, closed loop.
# Offline only: `merlin scenario convoy_centralized_static --offline [--agents N] [--seed S] [--json]`
# runs merlin_convoy.offline's 'centralized_static' case (docs/convoy.md gives its numbers and the
# parameters the text leaves open).  The decentralized scenarios (convoy_decentralized,
# convoy_experiment) run as nodes too.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Alg. 2 (5.5.1), static target: gamma* from the text's gamma_0, closed loop"
    offline_case: centralized_static
    agents: 5
    seed: 0
