<!--
  DexFruit pick-and-place scene (world frame: x towards the goal, z up, table top at z = 0).

  The paper's setup (Section V-A, Fig. 3): the fruit starts on a small pedestal in a white start
  square, the gripper starts ~20 cm from it, and the goal (a green square) is ~20 cm further on.
  The gripper is a parallel jaw with a DenseTact dome on each finger and a wrist camera angled
  towards the jaw. The wrist is a kinematic (mocap) body: the paper's xArm7 runs in position
  mode, so the end effector follows its Cartesian target; dexfruit.sim.env limits its speed.
  The fruit body, its contact pairs with the domes and its material are added by
  dexfruit.sim.scene from the fruit catalogue.

  Tool frame (the "tcp" site, midway between the dome apexes): x forward, y = closing axis
  (left finger on +y), z = approach direction (points down in a top-down grasp).
-->
<mujoco model="dexfruit_pick_place">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"
         />
  <visual>
    <!-- No shadow map, no reflections, coarse primitive tessellation: on a CPU renderer each
         would cost more than the whole rest of the frame (notes: default shadows ~30 ms). -->
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="8" numquads="1"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.55 0.55 0.55" specular="0.1 0.1 0.1"/>
  </visual>

  <default>
    <default class="static">
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.005 0.0001"/>
    </default>
    <default class="housing">
      <geom type="box" contype="2" conaffinity="1" rgba="0.15 0.15 0.17 1" mass="0.034"/>
    </default>
    <default class="dome">
      <!-- The domes touch the fruit only through explicit <pair>s (see scene.py), whose
           compliance comes from the fruit catalogue; bits 4 keep them out of default contacts. -->
      <geom type="sphere" size="0.0125" contype="4" conaffinity="4" rgba="0.85 0.85 0.82 1"
            mass="0.004"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.72 0.64 0.52" rgb2="0.68 0.60 0.49"
             width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
    <material name="start" rgba="0.96 0.96 0.96 1"/>
    <material name="goal" rgba="0.15 0.68 0.25 1"/>
    <material name="pedestal" rgba="0.92 0.92 0.9 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.3 -0.4 0.9" dir="-0.3 0.4 -0.9" diffuse="0.55 0.55 0.55"
           castshadow="false"/>
    <geom name="table" class="static" type="box" size="0.5 0.4 0.02" pos="0.05 0 -0.02"
          material="table"/>
    <geom name="start_square" type="box" size="0.05 0.05 0.0005" pos="0 0 0.0005" material="start"
          contype="0" conaffinity="0"/>
    <geom name="goal_square" type="box" size="0.05 0.05 0.0005" pos="0.2 0 0.0005" material="goal"
          contype="0" conaffinity="0"/>
    <!-- Pedestal: a short post with a three-prong cradle (top at z = 35 mm) that holds a
         strawberry tip-down without its tip touching the post. -->
    <body name="pedestal" pos="0 0 0">
      <geom name="pedestal_post" class="static" type="cylinder" size="0.014 0.01" pos="0 0 0.01"
            material="pedestal"/>
      <geom name="cradle_0" class="static" type="capsule" size="0.005"
            fromto="0.009 0 0.02 0.009 0 0.03" material="pedestal"/>
      <geom name="cradle_1" class="static" type="capsule" size="0.005"
            fromto="-0.0045 0.0078 0.02 -0.0045 0.0078 0.03" material="pedestal"/>
      <geom name="cradle_2" class="static" type="capsule" size="0.005"
            fromto="-0.0045 -0.0078 0.02 -0.0045 -0.0078 0.03" material="pedestal"/>
    </body>
    <camera name="overview" pos="0.1 -0.42 0.3" xyaxes="1 0 0 0 0.58 0.81" fovy="45"/>

    <!-- The commanded wrist pose: a mocap body. The hand follows it through a stiff weld, so
         the hand and the fruit it holds move with real velocities (a teleported mocap hand
         would defeat MuJoCo's velocity-level friction and let any grasp slide). -->
    <body name="wrist_target" mocap="true" pos="-0.12 0 0.2" quat="0 1 0 0"/>
    <body name="hand" pos="-0.12 0 0.2" quat="0 1 0 0" gravcomp="1">
      <freejoint name="hand_free"/>
      <site name="tcp" size="0.002" rgba="1 0 0 0.5"/>
      <geom name="palm" type="box" size="0.03 0.055 0.012" pos="0 0 -0.048"
            rgba="0.75 0.76 0.78 1" contype="2" conaffinity="1" mass="0.4"/>
      <geom name="flange" type="cylinder" size="0.035 0.02" pos="0 0 -0.08"
            rgba="0.85 0.86 0.88 1" contype="0" conaffinity="0" mass="0.1"/>
      <!-- RealSense D435i behind and above the jaw, angled towards it (colour camera: ~42 deg
           vertical field of view). -->
      <camera name="wrist" pos="-0.12 0 -0.07" xyaxes="0 1 0 0.514 0 -0.857" fovy="45"/>
      <geom name="camera_body" type="box" size="0.0125 0.045 0.0125" pos="-0.13 0 -0.075"
            quat="0.87 0 -0.5 0" rgba="0.2 0.2 0.22 1" contype="0" conaffinity="0" mass="0.07"/>
      <geom name="camera_mount" type="box" size="0.05 0.012 0.004" pos="-0.08 0 -0.085"
            rgba="0.6 0.6 0.62 1" contype="0" conaffinity="0" mass="0.05"/>
      <!-- Finger bodies sit at their dome centres; q = how far each finger has closed. -->
      <body name="left_finger" pos="0 0.0545 0" gravcomp="1">
        <joint name="left_slide" type="slide" axis="0 -1 0" range="0 0.042" damping="0.5"
               armature="0.02"/>
        <geom name="left_housing" class="housing" size="0.016 0.010 0.0215" pos="0 0.0225 -0.008"/>
        <geom name="left_dome" class="dome"/>
        <site name="left_sensor" pos="0 0 0" zaxis="0 -1 0" size="0.001"/>
      </body>
      <body name="right_finger" pos="0 -0.0545 0" gravcomp="1">
        <joint name="right_slide" type="slide" axis="0 1 0" range="0 0.042" damping="0.5"
               armature="0.02"/>
        <geom name="right_housing" class="housing" size="0.016 0.010 0.0215" pos="0 -0.0225 -0.008"/>
        <geom name="right_dome" class="dome"/>
        <site name="right_sensor" pos="0 0 0" zaxis="0 1 0" size="0.001"/>
      </body>
    </body>
  </worldbody>

  <equality>
    <weld name="wrist_servo" body1="hand" body2="wrist_target" solref="0.004 1"/>
    <!-- A parallel jaw: both fingers move together, as the xArm gripper's linkage does. -->
    <joint name="jaw_coupling" joint1="right_slide" joint2="left_slide" polycoef="0 1 0 0 0"
           solref="0.002 1"/>
  </equality>

  <contact>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>

  <actuator>
    <!-- Jaw servo; kp and force limit are set from the catalogue's [gripper] section. -->
    <position name="jaw" joint="left_slide" kp="8000" dampratio="1" ctrlrange="0 0.042"
              forcerange="-25 25"/>
  </actuator>
</mujoco>
