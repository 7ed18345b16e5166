<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 policy of scenario v_formation: written by `merlin sros2_policy v_formation`, do not edit.
     One enclave per robot (its controller, delay buffers, camera), one per shared
     node of the station, one for merlin param.  docs/security.md says how to
     make the keystore and the permission files from it. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/merlin/merlin1">
      <profiles>
        <profile ns="/merlin1" node="leader">
          <!-- leader -->
          <services reply="ALLOW">
            <service>/merlin1/leader/describe_parameters</service>
            <service>/merlin1/leader/get_parameter_types</service>
            <service>/merlin1/leader/get_parameters</service>
            <service>/merlin1/leader/get_type_description</service>
            <service>/merlin1/leader/list_parameters</service>
            <service>/merlin1/leader/set_parameters</service>
            <service>/merlin1/leader/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/merlin1/cmd_vel</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin1/teleop/cmd_vel</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin2">
      <profiles>
        <profile ns="/merlin2" node="delay_buffer">
          <!-- delay_buffer -->
          <services reply="ALLOW">
            <service>/merlin2/delay_buffer/describe_parameters</service>
            <service>/merlin2/delay_buffer/get_parameter_types</service>
            <service>/merlin2/delay_buffer/get_parameters</service>
            <service>/merlin2/delay_buffer/get_type_description</service>
            <service>/merlin2/delay_buffer/list_parameters</service>
            <service>/merlin2/delay_buffer/set_parameters</service>
            <service>/merlin2/delay_buffer/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/merlin2/leader/odom</topic>
            <topic>/merlin2/leader/odom/lockstep_ack</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/odom</topic>
          </topics>
        </profile>
        <profile ns="/merlin2" node="follower">
          <!-- follower -->
          <services reply="ALLOW">
            <service>/merlin2/follower/describe_parameters</service>
            <service>/merlin2/follower/get_parameter_types</service>
            <service>/merlin2/follower/get_parameters</service>
            <service>/merlin2/follower/get_type_description</service>
            <service>/merlin2/follower/list_parameters</service>
            <service>/merlin2/follower/set_parameters</service>
            <service>/merlin2/follower/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/formation_markers</topic>
            <topic>/merlin2/cmd_vel</topic>
            <topic>/merlin2/formation</topic>
            <topic>/merlin2/formation/values</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/tf</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin2/leader/odom</topic>
            <topic>/merlin2/leader/odom/lockstep_ack</topic>
            <topic>/merlin2/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin3">
      <profiles>
        <profile ns="/merlin3" node="delay_buffer">
          <!-- delay_buffer -->
          <services reply="ALLOW">
            <service>/merlin3/delay_buffer/describe_parameters</service>
            <service>/merlin3/delay_buffer/get_parameter_types</service>
            <service>/merlin3/delay_buffer/get_parameters</service>
            <service>/merlin3/delay_buffer/get_type_description</service>
            <service>/merlin3/delay_buffer/list_parameters</service>
            <service>/merlin3/delay_buffer/set_parameters</service>
            <service>/merlin3/delay_buffer/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/merlin3/leader/odom</topic>
            <topic>/merlin3/leader/odom/lockstep_ack</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin1/odom</topic>
          </topics>
        </profile>
        <profile ns="/merlin3" node="follower">
          <!-- follower -->
          <services reply="ALLOW">
            <service>/merlin3/follower/describe_parameters</service>
            <service>/merlin3/follower/get_parameter_types</service>
            <service>/merlin3/follower/get_parameters</service>
            <service>/merlin3/follower/get_type_description</service>
            <service>/merlin3/follower/list_parameters</service>
            <service>/merlin3/follower/set_parameters</service>
            <service>/merlin3/follower/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/formation_markers</topic>
            <topic>/merlin3/cmd_vel</topic>
            <topic>/merlin3/formation</topic>
            <topic>/merlin3/formation/values</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/tf</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin3/leader/odom</topic>
            <topic>/merlin3/leader/odom/lockstep_ack</topic>
            <topic>/merlin3/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin4">
      <profiles>
        <profile ns="/merlin4" node="delay_buffer">
          <!-- delay_buffer -->
          <services reply="ALLOW">
            <service>/merlin4/delay_buffer/describe_parameters</service>
            <service>/merlin4/delay_buffer/get_parameter_types</service>
            <service>/merlin4/delay_buffer/get_parameters</service>
            <service>/merlin4/delay_buffer/get_type_description</service>
            <service>/merlin4/delay_buffer/list_parameters</service>
            <service>/merlin4/delay_buffer/set_parameters</service>
            <service>/merlin4/delay_buffer/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/merlin4/leader/odom</topic>
            <topic>/merlin4/leader/odom/lockstep_ack</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin3/odom</topic>
          </topics>
        </profile>
        <profile ns="/merlin4" node="follower">
          <!-- follower -->
          <services reply="ALLOW">
            <service>/merlin4/follower/describe_parameters</service>
            <service>/merlin4/follower/get_parameter_types</service>
            <service>/merlin4/follower/get_parameters</service>
            <service>/merlin4/follower/get_type_description</service>
            <service>/merlin4/follower/list_parameters</service>
            <service>/merlin4/follower/set_parameters</service>
            <service>/merlin4/follower/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/formation_markers</topic>
            <topic>/merlin4/cmd_vel</topic>
            <topic>/merlin4/formation</topic>
            <topic>/merlin4/formation/values</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/tf</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin4/leader/odom</topic>
            <topic>/merlin4/leader/odom/lockstep_ack</topic>
            <topic>/merlin4/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/merlin5">
      <profiles>
        <profile ns="/merlin5" node="delay_buffer">
          <!-- delay_buffer -->
          <services reply="ALLOW">
            <service>/merlin5/delay_buffer/describe_parameters</service>
            <service>/merlin5/delay_buffer/get_parameter_types</service>
            <service>/merlin5/delay_buffer/get_parameters</service>
            <service>/merlin5/delay_buffer/get_type_description</service>
            <service>/merlin5/delay_buffer/list_parameters</service>
            <service>/merlin5/delay_buffer/set_parameters</service>
            <service>/merlin5/delay_buffer/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/merlin5/leader/odom</topic>
            <topic>/merlin5/leader/odom/lockstep_ack</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin3/odom</topic>
          </topics>
        </profile>
        <profile ns="/merlin5" node="follower">
          <!-- follower -->
          <services reply="ALLOW">
            <service>/merlin5/follower/describe_parameters</service>
            <service>/merlin5/follower/get_parameter_types</service>
            <service>/merlin5/follower/get_parameters</service>
            <service>/merlin5/follower/get_type_description</service>
            <service>/merlin5/follower/list_parameters</service>
            <service>/merlin5/follower/set_parameters</service>
            <service>/merlin5/follower/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/formation_markers</topic>
            <topic>/merlin5/cmd_vel</topic>
            <topic>/merlin5/formation</topic>
            <topic>/merlin5/formation/values</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/tf</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/merlin5/leader/odom</topic>
            <topic>/merlin5/leader/odom/lockstep_ack</topic>
            <topic>/merlin5/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/merlin/station/monitor">
      <profiles>
        <profile ns="/" node="monitor">
          <!-- monitor -->
          <services reply="ALLOW">
            <service>/monitor/describe_parameters</service>
            <service>/monitor/get_parameter_types</service>
            <service>/monitor/get_parameters</service>
            <service>/monitor/get_type_description</service>
            <service>/monitor/list_parameters</service>
            <service>/monitor/set_parameters</service>
            <service>/monitor/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/lockstep/observed</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/merlin1/odom</topic>
            <topic>/merlin2/formation</topic>
            <topic>/merlin2/odom</topic>
            <topic>/merlin3/formation</topic>
            <topic>/merlin3/odom</topic>
            <topic>/merlin4/formation</topic>
            <topic>/merlin4/odom</topic>
            <topic>/merlin5/formation</topic>
            <topic>/merlin5/odom</topic>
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
            <service>/merlin1/leader/describe_parameters</service>
            <service>/merlin1/leader/get_parameter_types</service>
            <service>/merlin1/leader/get_parameters</service>
            <service>/merlin1/leader/list_parameters</service>
            <service>/merlin1/leader/set_parameters</service>
            <service>/merlin1/leader/set_parameters_atomically</service>
            <service>/merlin2/delay_buffer/describe_parameters</service>
            <service>/merlin2/delay_buffer/get_parameter_types</service>
            <service>/merlin2/delay_buffer/get_parameters</service>
            <service>/merlin2/delay_buffer/list_parameters</service>
            <service>/merlin2/delay_buffer/set_parameters</service>
            <service>/merlin2/delay_buffer/set_parameters_atomically</service>
            <service>/merlin2/follower/describe_parameters</service>
            <service>/merlin2/follower/get_parameter_types</service>
            <service>/merlin2/follower/get_parameters</service>
            <service>/merlin2/follower/list_parameters</service>
            <service>/merlin2/follower/set_parameters</service>
            <service>/merlin2/follower/set_parameters_atomically</service>
            <service>/merlin3/delay_buffer/describe_parameters</service>
            <service>/merlin3/delay_buffer/get_parameter_types</service>
            <service>/merlin3/delay_buffer/get_parameters</service>
            <service>/merlin3/delay_buffer/list_parameters</service>
            <service>/merlin3/delay_buffer/set_parameters</service>
            <service>/merlin3/delay_buffer/set_parameters_atomically</service>
            <service>/merlin3/follower/describe_parameters</service>
            <service>/merlin3/follower/get_parameter_types</service>
            <service>/merlin3/follower/get_parameters</service>
            <service>/merlin3/follower/list_parameters</service>
            <service>/merlin3/follower/set_parameters</service>
            <service>/merlin3/follower/set_parameters_atomically</service>
            <service>/merlin4/delay_buffer/describe_parameters</service>
            <service>/merlin4/delay_buffer/get_parameter_types</service>
            <service>/merlin4/delay_buffer/get_parameters</service>
            <service>/merlin4/delay_buffer/list_parameters</service>
            <service>/merlin4/delay_buffer/set_parameters</service>
            <service>/merlin4/delay_buffer/set_parameters_atomically</service>
            <service>/merlin4/follower/describe_parameters</service>
            <service>/merlin4/follower/get_parameter_types</service>
            <service>/merlin4/follower/get_parameters</service>
            <service>/merlin4/follower/list_parameters</service>
            <service>/merlin4/follower/set_parameters</service>
            <service>/merlin4/follower/set_parameters_atomically</service>
            <service>/merlin5/delay_buffer/describe_parameters</service>
            <service>/merlin5/delay_buffer/get_parameter_types</service>
            <service>/merlin5/delay_buffer/get_parameters</service>
            <service>/merlin5/delay_buffer/list_parameters</service>
            <service>/merlin5/delay_buffer/set_parameters</service>
            <service>/merlin5/delay_buffer/set_parameters_atomically</service>
            <service>/merlin5/follower/describe_parameters</service>
            <service>/merlin5/follower/get_parameter_types</service>
            <service>/merlin5/follower/get_parameters</service>
            <service>/merlin5/follower/list_parameters</service>
            <service>/merlin5/follower/set_parameters</service>
            <service>/merlin5/follower/set_parameters_atomically</service>
            <service>/monitor/describe_parameters</service>
            <service>/monitor/get_parameter_types</service>
            <service>/monitor/get_parameters</service>
            <service>/monitor/list_parameters</service>
            <service>/monitor/set_parameters</service>
            <service>/monitor/set_parameters_atomically</service>
            <service>/sim/describe_parameters</service>
            <service>/sim/get_parameter_types</service>
            <service>/sim/get_parameters</service>
            <service>/sim/list_parameters</service>
            <service>/sim/set_parameters</service>
            <service>/sim/set_parameters_atomically</service>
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
            <topic>/merlin4/odom</topic>
            <topic>/merlin5/odom</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/lockstep/observed</topic>
            <topic>/merlin1/cmd_vel</topic>
            <topic>/merlin2/cmd_vel</topic>
            <topic>/merlin3/cmd_vel</topic>
            <topic>/merlin4/cmd_vel</topic>
            <topic>/merlin5/cmd_vel</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
