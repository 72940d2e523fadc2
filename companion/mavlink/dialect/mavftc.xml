<?xml version="1.0"?>
<!-- mavftc dialect: what common.xml cannot say (FTC status, mixer compensation, simulator truth).
     Message ids 52000-52099: outside 0-255 (MAVLink 1 space), common (300-10000) and
     ardupilotmega (11000-11999). Regenerate the Python module with:
       python -m companion.dialect.generate
     tests/unit/test_dialect.py proves the committed module matches this XML. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="MAVFTC_SEVERITY">
      <description>Fault severity level (paper section 4.1).</description>
      <entry value="0" name="MAVFTC_SEVERITY_NA"><description>Within what the normal controller tolerates (or no fault).</description></entry>
      <entry value="1" name="MAVFTC_SEVERITY_PFTA"><description>Within what the passive FTC controller tolerates.</description></entry>
      <entry value="2" name="MAVFTC_SEVERITY_AFTA"><description>Within what active FTC (compensation) tolerates.</description></entry>
      <entry value="3" name="MAVFTC_SEVERITY_PARKING"><description>Beyond active FTC: fault parking (hover, land, motors off).</description></entry>
      <entry value="4" name="MAVFTC_SEVERITY_ROTOR_LOST"><description>A rotor is lost (its effectiveness below a bound): parking cannot fly it; the rotor-loss landing.</description></entry>
    </enum>
    <enum name="MAVFTC_STRATEGY">
      <description>Fault-tolerant control strategy in use.</description>
      <entry value="0" name="MAVFTC_STRATEGY_NONE"><description>Normal controller, no compensation.</description></entry>
      <entry value="1" name="MAVFTC_STRATEGY_PFTC"><description>Passive FTC controller profile (eq. 42).</description></entry>
      <entry value="2" name="MAVFTC_STRATEGY_AFTC"><description>Active FTC: additive offsets and rotor effectiveness (eq. 43).</description></entry>
      <entry value="3" name="MAVFTC_STRATEGY_PARKING"><description>Fault parking with compensation kept on.</description></entry>
      <entry value="4" name="MAVFTC_STRATEGY_ROTOR_LOSS"><description>Rotor-loss landing: the autopilot flies the remaining rotors (spinning descent, motors off at touchdown); no compensation.</description></entry>
    </enum>
    <enum name="MAVFTC_CHANNEL">
      <description>Which estimate channel an FTC status refers to.</description>
      <entry value="0" name="MAVFTC_CHANNEL_NONE"><description>No channel.</description></entry>
      <entry value="1" name="MAVFTC_CHANNEL_THRUST"><description>Collective thrust U_T.</description></entry>
      <entry value="2" name="MAVFTC_CHANNEL_ROLL"><description>Roll torque.</description></entry>
      <entry value="3" name="MAVFTC_CHANNEL_PITCH"><description>Pitch torque.</description></entry>
      <entry value="4" name="MAVFTC_CHANNEL_YAW"><description>Yaw torque.</description></entry>
      <entry value="5" name="MAVFTC_CHANNEL_ROTOR"><description>A single rotor (see isolated_rotor).</description></entry>
    </enum>
    <enum name="MAVFTC_PARKING_PHASE">
      <description>Progress of fault parking (paper section 4.2.4, Fig. 4).</description>
      <entry value="0" name="MAVFTC_PARKING_NONE"><description>Not parking.</description></entry>
      <entry value="1" name="MAVFTC_PARKING_HOLD"><description>Holding position until stable.</description></entry>
      <entry value="2" name="MAVFTC_PARKING_LAND"><description>Landing.</description></entry>
      <entry value="3" name="MAVFTC_PARKING_DISARM"><description>Landed, motors being turned off.</description></entry>
      <entry value="4" name="MAVFTC_PARKING_DONE"><description>Motors off.</description></entry>
      <entry value="5" name="MAVFTC_PARKING_FAILED"><description>A parking command was not accepted.</description></entry>
    </enum>
    <enum name="MAVFTC_CAPABILITY" bitmask="true">
      <description>What the companion can do on this link's autopilot.</description>
      <entry value="1" name="MAVFTC_CAPABILITY_DETECTION"><description>Fault detection.</description></entry>
      <entry value="2" name="MAVFTC_CAPABILITY_ESTIMATION"><description>Fault magnitude estimation.</description></entry>
      <entry value="4" name="MAVFTC_CAPABILITY_ISOLATION"><description>Faulty rotor isolation.</description></entry>
      <entry value="8" name="MAVFTC_CAPABILITY_PFTC"><description>The autopilot has a PFTC controller profile.</description></entry>
      <entry value="16" name="MAVFTC_CAPABILITY_COMPENSATION"><description>The autopilot accepts mixer compensation (FTC_COMPENSATION).</description></entry>
      <entry value="32" name="MAVFTC_CAPABILITY_PARKING"><description>Fault parking (hold, land, disarm).</description></entry>
      <entry value="64" name="MAVFTC_CAPABILITY_ROTOR_LOSS_LANDING"><description>The autopilot lands on the remaining rotors after a rotor loss (MAV_CMD_USER_1: param1 lost rotor, param2 descent speed).</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="52000" name="FTC_COMPENSATION">
      <description>Companion to autopilot: fault compensation to apply (eq. 43). The autopilot holds the last value until a new one arrives; strategy NONE clears it.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot time of the estimate this compensation is based on.</field>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint8_t" name="strategy" enum="MAVFTC_STRATEGY">Strategy to apply.</field>
      <field type="float[4]" name="u_offset">Additive offsets on (U_T [N], U_roll [N m], U_pitch [N m], U_yaw [N m]), body FLU axes of the model; roll/pitch/yaw about FRD are (x, -y, -z) of these.</field>
      <field type="uint8_t" name="rotor_count">Number of valid entries in rotor_effectiveness.</field>
      <field type="float[8]" name="rotor_effectiveness">Per-rotor effectiveness 1 - f_i (1 = healthy), by motor number (index 0 = motor 1); the mixer divides by it.</field>
    </message>
    <message id="52001" name="FTC_STATUS">
      <description>Companion: what the fault-tolerant control supervisor sees and decides.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot time of the newest sample used.</field>
      <field type="uint8_t" name="severity" enum="MAVFTC_SEVERITY">Current severity level.</field>
      <field type="uint8_t" name="strategy" enum="MAVFTC_STRATEGY">Strategy in use.</field>
      <field type="uint8_t" name="channel" enum="MAVFTC_CHANNEL">Channel that sets the severity.</field>
      <field type="uint8_t" name="isolated_rotor">Faulty rotor (motor number), 0 if none isolated.</field>
      <field type="uint8_t" name="parking_phase" enum="MAVFTC_PARKING_PHASE">Fault-parking phase.</field>
      <field type="uint8_t" name="detected">1 if the detection observer's residual has confirmed a fault.</field>
      <field type="uint32_t" name="capabilities" enum="MAVFTC_CAPABILITY" display="bitmask">What the companion can do with this autopilot.</field>
      <field type="float[4]" name="fault_estimate">Estimated (f_T [N], f_roll [N m], f_pitch [N m], f_yaw [N m]), model axes (FLU).</field>
      <field type="float" name="residual_norm">Detection residual norm (position/attitude units, weighted).</field>
      <field type="uint8_t" name="rotor_count">Number of valid entries in rotor_fault_estimate.</field>
      <field type="float[8]" name="rotor_fault_estimate" units="rad2/s2">Estimated per-rotor squared-speed offset, by motor number.</field>
    </message>
    <message id="52002" name="FTC_SIM_TRUTH">
      <description>Simulator to test tools: ground truth (only with --truth). Never sent by a real autopilot.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="uint32_t" name="time_boot_ms" units="ms">Simulation time.</field>
      <field type="float[4]" name="u_fault">True fault on (U_T [N], U_roll, U_pitch, U_yaw [N m]), model axes (FLU).</field>
      <field type="uint8_t" name="rotor_count">Number of valid rotor entries.</field>
      <field type="float[8]" name="rotor_omega_sq_offset" units="rad2/s2">True per-rotor squared-speed offset (effective minus healthy).</field>
      <field type="float[8]" name="rotor_effectiveness">True per-rotor effectiveness (effective over healthy squared speed).</field>
      <field type="float[3]" name="position_ned" units="m">True position, NED.</field>
      <field type="float[3]" name="velocity_ned" units="m/s">True velocity, NED.</field>
      <field type="float[3]" name="attitude_rpy" units="rad">True roll, pitch, yaw (FRD).</field>
      <field type="uint8_t" name="crashed">1 if the simulator has recorded a crash.</field>
    </message>
    <message id="52003" name="FTC_COMPENSATION_STATE">
      <description>Autopilot to companion: the compensation the autopilot is applying now, sent at 1 Hz and at every change, so that a companion that (re)starts mid-flight sees what the vehicle flies with.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot time of this report.</field>
      <field type="uint32_t" name="estimate_time_boot_ms" units="ms">time_boot_ms of the FTC_COMPENSATION in force (0: none applied since boot).</field>
      <field type="uint8_t" name="strategy" enum="MAVFTC_STRATEGY">Strategy in force.</field>
      <field type="uint8_t" name="source_system">System ID of the sender of the compensation in force (0: none).</field>
      <field type="uint8_t" name="source_component">Component ID of the sender of the compensation in force (0: none).</field>
      <field type="float[4]" name="u_offset">Additive offsets in force on (U_T [N], U_roll [N m], U_pitch [N m], U_yaw [N m]), model axes (FLU), as in FTC_COMPENSATION.</field>
      <field type="uint8_t" name="rotor_count">Number of valid entries in rotor_effectiveness.</field>
      <field type="float[8]" name="rotor_effectiveness">Per-rotor effectiveness in force, by motor number (1 = healthy).</field>
      <field type="uint8_t" name="failsafe">1 if the companion-loss failsafe has taken over (the compensation is no longer being updated).</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming. MAVLink's own message (common.xml until it was moved out; PX4 streams it), defined here field for field as MAVLink defines it so that it is the same on the wire (CRC extra 10): the pinned pymavlink's common.xml no longer carries it.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message. minValue = 0, maxValue = 60, increment = 4.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX Epoch time or time since system boot). The receiving end can infer timestamp format (since 1.1.1970 or since system boot) by checking for the magnitude of the number.</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC (negative for reverse rotation).</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
    </message>
  </messages>
</mavlink>
