# Cosine-Kuramoto balanced deployment (5.7), Fig. 5.4: 10 agents at random angles, K = 10.
# Offline only: `merlin scenario convoy_deploy --offline [--agents N] [--seed S] [--json]`
# runs merlin_convoy.offline's 'deploy' case (docs/convoy.md gives its numbers and the
# parameters the text leaves open).  The decentralized scenarios (convoy_decentralized,
# convoy_experiment) run as nodes too.

merlin_scenario:
  ros__parameters:
    controller: convoy
    description: "Cosine-Kuramoto balanced deployment (5.7), Fig. 5.4: 10 agents at random angles, K = 10"
    offline_case: deploy
    agents: 10
    seed: 0
