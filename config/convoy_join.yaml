# Joining of new agents (Fig. 5.5): 4 settled agents plus 4 newcomers, K = 10.
# Offline only: `merlin scenario convoy_join --offline [--agents N] [--seed S] [--json]`
# runs merlin_convoy.offline's 'join' case (docs/convoy.md gives its numbers and the
# parameters the text leaves open).  The decentralized scenarios (convoy_decentralized,
# convoy_experiment) run as nodes too.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Joining of new agents (Fig. 5.5): 4 settled agents plus 4 newcomers, K = 10"
    offline_case: join
    agents: 8
    seed: 0
