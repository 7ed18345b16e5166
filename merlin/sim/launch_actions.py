"""Turn any scenario's node list into ``launch_ros`` actions (needs ``launch_ros``)."""
import tempfile

from merlin.sim import scenario as S


def scenario_actions(name_or_path, summary_file=None):
    """
    Return a ``launch_ros.actions.Node`` for every node of the scenario.

    The node list is the controller plug-in's ``node_specs`` (formation or
    convoy), the same the ``merlin scenario`` runner starts; the params file
    is the plug-in's (a convoy's drawn poses and ring go to a temporary
    directory).
    """
    from launch_ros.actions import Node

    scn = S.load(name_or_path)
    plug = scn.controller
    if getattr(scn, 'offline_only', None):
        raise S.ScenarioError(f'{scn.name}: {scn.offline_only}')
    params_file = plug.params_file(scn, tempfile.mkdtemp(prefix=f'merlin-{scn.name}-'))
    actions = []
    for spec in plug.node_specs(scn, summary_file=summary_file):
        params = [str(params_file), dict(spec.parameters)]
        if spec.sim_time and spec.executable != 'sim':   # lockstep nodes read stamps
            params.append({'use_sim_time': True})
        actions.append(Node(package='merlin', executable=spec.executable, name=spec.name,
                            namespace=spec.namespace or None, parameters=params,
                            remappings=list(spec.remappings), arguments=list(spec.arguments),
                            output='screen'))
    return actions
