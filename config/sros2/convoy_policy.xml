<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 policy of scenario convoy_experiment: written by `merlin sros2_policy convoy_experiment`, do not edit.
     One enclave per robot (its controller, delay buffers, camera), one per shared
     node of the station, one for merlin param.  docs/security.md says how to
     make the keystore and the permission files from it. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/merlin/merlin1">
      <profiles>
        <profile ns="/merlin1" node="convoy_agent">
          <!-- convoy_agent -->
          <services reply="ALLOW">
            <service>/merlin1/convoy_agent/describe_parameters</service>
            <service>/merlin1/convoy_agent/get_parameter_types</service>
            <service>/merlin1/convoy_agent/get_parameters</service>
            <service>/merlin1/convoy_agent/get_type_description</service>
            <service>/merlin1/convoy_agent/list_parameters</service>
            <service>/merlin1/convoy_agent/set_parameters</service>
            <service>/merlin1/convoy_agent/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/merlin1/cmd_vel</topic>
            <topic>/merlin1/convoy</topic>
            <topic>/merlin1/convoy/gamma</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/convoy/gamma</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/convoy/gamma</topic>
            <topic>/merlin3/odom</topic>
            <topic>/target/odom</topic>
            <topic>/target/radius</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin2">
      <profiles>
        <profile ns="/merlin2" node="convoy_agent">
          <!-- convoy_agent -->
          <services reply="ALLOW">
            <service>/merlin2/convoy_agent/describe_parameters</service>
            <service>/merlin2/convoy_agent/get_parameter_types</service>
            <service>/merlin2/convoy_agent/get_parameters</service>
            <service>/merlin2/convoy_agent/get_type_description</service>
            <service>/merlin2/convoy_agent/list_parameters</service>
            <service>/merlin2/convoy_agent/set_parameters</service>
            <service>/merlin2/convoy_agent/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/merlin2/cmd_vel</topic>
            <topic>/merlin2/convoy</topic>
            <topic>/merlin2/convoy/gamma</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/convoy/gamma</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/convoy/gamma</topic>
            <topic>/merlin3/odom</topic>
            <topic>/target/odom</topic>
            <topic>/target/radius</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin3">
      <profiles>
        <profile ns="/merlin3" node="convoy_agent">
          <!-- convoy_agent -->
          <services reply="ALLOW">
            <service>/merlin3/convoy_agent/describe_parameters</service>
            <service>/merlin3/convoy_agent/get_parameter_types</service>
            <service>/merlin3/convoy_agent/get_parameters</service>
            <service>/merlin3/convoy_agent/get_type_description</service>
            <service>/merlin3/convoy_agent/list_parameters</service>
            <service>/merlin3/convoy_agent/set_parameters</service>
            <service>/merlin3/convoy_agent/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/merlin3/cmd_vel</topic>
            <topic>/merlin3/convoy</topic>
            <topic>/merlin3/convoy/gamma</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/convoy/gamma</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/convoy/gamma</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/odom</topic>
            <topic>/target/odom</topic>
            <topic>/target/radius</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/station/convoy_monitor">
      <profiles>
        <profile ns="/" node="convoy_monitor">
          <!-- convoy_monitor -->
          <services reply="ALLOW">
            <service>/convoy_monitor/describe_parameters</service>
            <service>/convoy_monitor/get_parameter_types</service>
            <service>/convoy_monitor/get_parameters</service>
            <service>/convoy_monitor/get_type_description</service>
            <service>/convoy_monitor/list_parameters</service>
            <service>/convoy_monitor/set_parameters</service>
            <service>/convoy_monitor/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/lockstep/observed</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/merlin1/cmd_vel</topic>
            <topic>/merlin1/convoy</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/cmd_vel</topic>
            <topic>/merlin2/convoy</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/cmd_vel</topic>
            <topic>/merlin3/convoy</topic>
            <topic>/merlin3/odom</topic>
            <topic>/target/odom</topic>
            <topic>/target/radius</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/station/operator">
      <profiles>
        <profile ns="/" node="_merlin_param">
          <!-- param -->
          <services reply="ALLOW">
            <service>/_merlin_param/describe_parameters</service>
            <service>/_merlin_param/get_parameter_types</service>
            <service>/_merlin_param/get_parameters</service>
            <service>/_merlin_param/get_type_description</service>
            <service>/_merlin_param/list_parameters</service>
            <service>/_merlin_param/set_parameters</service>
            <service>/_merlin_param/set_parameters_atomically</service>
          </services>
          <services request="ALLOW">
            <service>/convoy_monitor/describe_parameters</service>
            <service>/convoy_monitor/get_parameter_types</service>
            <service>/convoy_monitor/get_parameters</service>
            <service>/convoy_monitor/list_parameters</service>
            <service>/convoy_monitor/set_parameters</service>
            <service>/convoy_monitor/set_parameters_atomically</service>
            <service>/merlin1/convoy_agent/describe_parameters</service>
            <service>/merlin1/convoy_agent/get_parameter_types</service>
            <service>/merlin1/convoy_agent/get_parameters</service>
            <service>/merlin1/convoy_agent/list_parameters</service>
            <service>/merlin1/convoy_agent/set_parameters</service>
            <service>/merlin1/convoy_agent/set_parameters_atomically</service>
            <service>/merlin2/convoy_agent/describe_parameters</service>
            <service>/merlin2/convoy_agent/get_parameter_types</service>
            <service>/merlin2/convoy_agent/get_parameters</service>
            <service>/merlin2/convoy_agent/list_parameters</service>
            <service>/merlin2/convoy_agent/set_parameters</service>
            <service>/merlin2/convoy_agent/set_parameters_atomically</service>
            <service>/merlin3/convoy_agent/describe_parameters</service>
            <service>/merlin3/convoy_agent/get_parameter_types</service>
            <service>/merlin3/convoy_agent/get_parameters</service>
            <service>/merlin3/convoy_agent/list_parameters</service>
            <service>/merlin3/convoy_agent/set_parameters</service>
            <service>/merlin3/convoy_agent/set_parameters_atomically</service>
            <service>/sim/describe_parameters</service>
            <service>/sim/get_parameter_types</service>
            <service>/sim/get_parameters</service>
            <service>/sim/list_parameters</service>
            <service>/sim/set_parameters</service>
            <service>/sim/set_parameters_atomically</service>
            <service>/target/target/describe_parameters</service>
            <service>/target/target/get_parameter_types</service>
            <service>/target/target/get_parameters</service>
            <service>/target/target/list_parameters</service>
            <service>/target/target/set_parameters</service>
            <service>/target/target/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/station/sim">
      <profiles>
        <profile ns="/" node="sim">
          <!-- sim -->
          <services reply="ALLOW">
            <service>/sim/describe_parameters</service>
            <service>/sim/get_parameter_types</service>
            <service>/sim/get_parameters</service>
            <service>/sim/get_type_description</service>
            <service>/sim/list_parameters</service>
            <service>/sim/set_parameters</service>
            <service>/sim/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/odom</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/lockstep/observed</topic>
            <topic>/merlin1/cmd_vel</topic>
            <topic>/merlin2/cmd_vel</topic>
            <topic>/merlin3/cmd_vel</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/station/target">
      <profiles>
        <profile ns="/target" node="target">
          <!-- target -->
          <services reply="ALLOW">
            <service>/target/target/describe_parameters</service>
            <service>/target/target/get_parameter_types</service>
            <service>/target/target/get_parameters</service>
            <service>/target/target/get_type_description</service>
            <service>/target/target/list_parameters</service>
            <service>/target/target/set_parameters</service>
            <service>/target/target/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/target/odom</topic>
            <topic>/target/radius</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
