<!--
  RobotMDM biped: a 20-DoF bipedal character, about 0.84 m tall and 16.2 kg (DESIGN.md, "The robot").

  Frames: x forward, y left, z up; metres, kilograms, radians, seconds.
  Sign conventions (right-hand rule about each joint axis):
    hip_pitch, knee, ankle_pitch, shoulder_pitch, elbow, neck_pitch: axis +y,
      a positive angle swings the distal link backward / down (knee flexion is positive,
      hip and shoulder flexion, i.e. raising the limb forward, are negative, elbow flexion negative);
    hip_roll, shoulder_roll: axis +x, positive moves the limb towards +y (left abduction);
    hip_yaw, shoulder_yaw, head_yaw: axis +z, positive turns to the left.
  At q = 0 the robot stands straight with both soles flat on z = 0 when the root (torso) origin
  is at z = 0.515 m.

  Actuators: position servos (PD) with torque limits; the speed limit of each actuator class is
  stored in the actuator's user data: user = "max_speed_rad_s class_id" (class 0: leg, Unitree
  A1-class, 33.5 N m, 21 rad/s; class 1: arm/neck, Dynamixel XH540-class, 7 N m, 4.8 rad/s).
  Collision: every body has capsule/box/sphere geometry; parent-child pairs are excluded by
  MuJoCo itself, the other pairs allowed to touch are listed in <contact><exclude>.
-->
<mujoco model="robotmdm_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" gravity="0 0 -9.81"/>
  <size nuser_actuator="2"/>

  <default>
    <joint damping="0.2" armature="0.012" limited="true"/>
    <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.02 0.01" rgba="0.75 0.77 0.80 1"/>
    <position kp="100" kv="2.0" forcerange="-33.5 33.5" user="21 0"/>
    <default class="arm">
      <joint damping="0.1" armature="0.005"/>
      <position kp="8" kv="0.3" forcerange="-7 7" user="4.8 1"/>
    </default>
    <default class="neck">
      <joint damping="0.05" armature="0.005"/>
      <position kp="5" kv="0.2" forcerange="-7 7" user="4.8 1"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.6 0.6 0.6 1"/>

    <body name="torso" pos="0 0 0.515">
      <freejoint name="root"/>
      <geom name="pelvis" type="box" pos="0 0 0" size="0.06 0.09 0.05" mass="2.4"/>
      <geom name="chest" type="box" pos="0 0 0.12" size="0.07 0.11 0.08" mass="3.6" rgba="0.30 0.45 0.70 1"/>

      <!-- Left leg -->
      <body name="left_hip_yaw_link" pos="0 0.07 -0.03">
        <joint name="left_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <geom name="left_hip_yaw_link" type="sphere" pos="0 0 -0.01" size="0.035" mass="0.35"/>
        <body name="left_hip_roll_link" pos="0 0 -0.04">
          <joint name="left_hip_roll" axis="1 0 0" range="-0.4 0.6"/>
          <geom name="left_hip_roll_link" type="sphere" size="0.035" mass="0.55"/>
          <body name="left_thigh" pos="0 0 0">
            <joint name="left_hip_pitch" axis="0 1 0" range="-1.9 0.6"/>
            <geom name="left_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.17" size="0.035" mass="1.35"/>
            <body name="left_shank" pos="0 0 -0.2">
              <joint name="left_knee" axis="0 1 0" range="0 2.3"/>
              <geom name="left_shank" type="capsule" fromto="0 0 -0.03 0 0 -0.17" size="0.03" mass="0.85"/>
              <body name="left_foot" pos="0 0 -0.2">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-0.9 0.9"/>
                <geom name="left_foot" type="box" pos="0.02 0 -0.025" size="0.08 0.035 0.02" mass="0.45"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- Right leg -->
      <body name="right_hip_yaw_link" pos="0 -0.07 -0.03">
        <joint name="right_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <geom name="right_hip_yaw_link" type="sphere" pos="0 0 -0.01" size="0.035" mass="0.35"/>
        <body name="right_hip_roll_link" pos="0 0 -0.04">
          <joint name="right_hip_roll" axis="1 0 0" range="-0.6 0.4"/>
          <geom name="right_hip_roll_link" type="sphere" size="0.035" mass="0.55"/>
          <body name="right_thigh" pos="0 0 0">
            <joint name="right_hip_pitch" axis="0 1 0" range="-1.9 0.6"/>
            <geom name="right_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.17" size="0.035" mass="1.35"/>
            <body name="right_shank" pos="0 0 -0.2">
              <joint name="right_knee" axis="0 1 0" range="0 2.3"/>
              <geom name="right_shank" type="capsule" fromto="0 0 -0.03 0 0 -0.17" size="0.03" mass="0.85"/>
              <body name="right_foot" pos="0 0 -0.2">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-0.9 0.9"/>
                <geom name="right_foot" type="box" pos="0.02 0 -0.025" size="0.08 0.035 0.02" mass="0.45"/>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- Left arm -->
      <body name="left_shoulder_pitch_link" pos="0 0.14 0.17">
        <joint name="left_shoulder_pitch" class="arm" axis="0 1 0" range="-3.1 1.0"/>
        <geom name="left_shoulder_pitch_link" type="sphere" size="0.03" mass="0.15"/>
        <body name="left_shoulder_roll_link" pos="0 0.03 0">
          <joint name="left_shoulder_roll" class="arm" axis="1 0 0" range="-0.3 2.8"/>
          <geom name="left_shoulder_roll_link" type="sphere" size="0.03" mass="0.15"/>
          <body name="left_upper_arm" pos="0 0 0">
            <joint name="left_shoulder_yaw" class="arm" axis="0 0 1" range="-1.6 1.6"/>
            <geom name="left_upper_arm" type="capsule" fromto="0 0 -0.03 0 0 -0.13" size="0.028" mass="0.45"/>
            <body name="left_forearm" pos="0 0 -0.15">
              <joint name="left_elbow" class="arm" axis="0 1 0" range="-2.4 0"/>
              <geom name="left_forearm" type="capsule" fromto="0 0 -0.02 0 0 -0.12" size="0.024" mass="0.25"/>
              <geom name="left_hand" type="sphere" pos="0 0 -0.15" size="0.03" mass="0.1" rgba="0.30 0.45 0.70 1"/>
            </body>
          </body>
        </body>
      </body>

      <!-- Right arm -->
      <body name="right_shoulder_pitch_link" pos="0 -0.14 0.17">
        <joint name="right_shoulder_pitch" class="arm" axis="0 1 0" range="-3.1 1.0"/>
        <geom name="right_shoulder_pitch_link" type="sphere" size="0.03" mass="0.15"/>
        <body name="right_shoulder_roll_link" pos="0 -0.03 0">
          <joint name="right_shoulder_roll" class="arm" axis="1 0 0" range="-2.8 0.3"/>
          <geom name="right_shoulder_roll_link" type="sphere" size="0.03" mass="0.15"/>
          <body name="right_upper_arm" pos="0 0 0">
            <joint name="right_shoulder_yaw" class="arm" axis="0 0 1" range="-1.6 1.6"/>
            <geom name="right_upper_arm" type="capsule" fromto="0 0 -0.03 0 0 -0.13" size="0.028" mass="0.45"/>
            <body name="right_forearm" pos="0 0 -0.15">
              <joint name="right_elbow" class="arm" axis="0 1 0" range="-2.4 0"/>
              <geom name="right_forearm" type="capsule" fromto="0 0 -0.02 0 0 -0.12" size="0.024" mass="0.25"/>
              <geom name="right_hand" type="sphere" pos="0 0 -0.15" size="0.03" mass="0.1" rgba="0.30 0.45 0.70 1"/>
            </body>
          </body>
        </body>
      </body>

      <!-- Neck and head -->
      <body name="neck" pos="0 0 0.215">
        <joint name="neck_pitch" class="neck" axis="0 1 0" range="-0.6 0.8"/>
        <geom name="neck" type="capsule" fromto="0 0 0 0 0 0.025" size="0.022" mass="0.15"/>
        <body name="head" pos="0 0 0.035">
          <joint name="head_yaw" class="neck" axis="0 0 1" range="-1.5 1.5"/>
          <geom name="head" type="sphere" pos="0.01 0 0.01" size="0.065" mass="0.75" rgba="0.30 0.45 0.70 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- Pairs allowed to touch besides parent-child: links joined through the small joint
         housings of the hips, shoulders and neck. -->
    <exclude body1="torso" body2="left_hip_roll_link"/>
    <exclude body1="torso" body2="left_thigh"/>
    <exclude body1="left_hip_yaw_link" body2="left_thigh"/>
    <exclude body1="torso" body2="right_hip_roll_link"/>
    <exclude body1="torso" body2="right_thigh"/>
    <exclude body1="right_hip_yaw_link" body2="right_thigh"/>
    <exclude body1="left_hip_yaw_link" body2="right_hip_yaw_link"/>
    <exclude body1="torso" body2="left_shoulder_roll_link"/>
    <exclude body1="torso" body2="left_upper_arm"/>
    <exclude body1="left_shoulder_pitch_link" body2="left_upper_arm"/>
    <exclude body1="torso" body2="right_shoulder_roll_link"/>
    <exclude body1="torso" body2="right_upper_arm"/>
    <exclude body1="right_shoulder_pitch_link" body2="right_upper_arm"/>
    <exclude body1="torso" body2="head"/>
  </contact>

  <actuator>
    <position name="left_hip_yaw" joint="left_hip_yaw"/>
    <position name="left_hip_roll" joint="left_hip_roll"/>
    <position name="left_hip_pitch" joint="left_hip_pitch"/>
    <position name="left_knee" joint="left_knee"/>
    <position name="left_ankle_pitch" joint="left_ankle_pitch"/>
    <position name="right_hip_yaw" joint="right_hip_yaw"/>
    <position name="right_hip_roll" joint="right_hip_roll"/>
    <position name="right_hip_pitch" joint="right_hip_pitch"/>
    <position name="right_knee" joint="right_knee"/>
    <position name="right_ankle_pitch" joint="right_ankle_pitch"/>
    <position name="left_shoulder_pitch" joint="left_shoulder_pitch" class="arm"/>
    <position name="left_shoulder_roll" joint="left_shoulder_roll" class="arm"/>
    <position name="left_shoulder_yaw" joint="left_shoulder_yaw" class="arm"/>
    <position name="left_elbow" joint="left_elbow" class="arm"/>
    <position name="right_shoulder_pitch" joint="right_shoulder_pitch" class="arm"/>
    <position name="right_shoulder_roll" joint="right_shoulder_roll" class="arm"/>
    <position name="right_shoulder_yaw" joint="right_shoulder_yaw" class="arm"/>
    <position name="right_elbow" joint="right_elbow" class="arm"/>
    <position name="neck_pitch" joint="neck_pitch" class="neck"/>
    <position name="head_yaw" joint="head_yaw" class="neck"/>
  </actuator>

  <keyframe>
    <key name="stand" qpos="0 0 0.515 1 0 0 0  0 0 0 0 0  0 0 0 0 0  0 0 0 0  0 0 0 0  0 0"/>
  </keyframe>
</mujoco>
