"""Turn a scenario's node list into ``launch_ros`` actions (needs ``launch_ros``)."""
from merlin_formation import scenario as S


def scenario_actions(name_or_path, summary_file=None):
    """``launch_ros.actions.Node`` for every :func:`merlin_formation.scenario.node_specs` entry."""
    from launch_ros.actions import Node

    scn = S.load(name_or_path)
    actions = []
    for spec in S.node_specs(scn, summary_file=summary_file):
        params = [str(scn.path), dict(spec.parameters)]
        if spec.sim_time and spec.executable != 'sim':   # lockstep nodes read stamps
            params.append({'use_sim_time': True})
        actions.append(Node(package='merlin', executable=spec.executable, name=spec.name,
                            namespace=spec.namespace or None, parameters=params,
                            remappings=list(spec.remappings), arguments=list(spec.arguments),
                            output='screen'))
    return actions
