<!--
  The loco-manipulation scene: floor, lights, cameras, a pick table with a box on it, a place table, and the
  grasp weld. The G1 is attached into this scene at load time from example-robot-data's URDF
  (g1_locomanip_env/scene.py). Sizes, positions, masses and friction of the tables and the box are set from
  g1_locomanip_env.config.SceneConfig at load time: the values below are only placeholders.

  Collision bits (contype / conaffinity): 1 static world (floor, table tops), 2 feet, 4 object, 8 hands.
  Static geoms accept feet, object and hands; the object accepts hands; nothing else collides.
-->
<mujoco model="g1_locomanip_scene">
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global offwidth="1280" offheight="720" azimuth="150" elevation="-20"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="512" height="512"
             mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="floor" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1"/>
    <material name="wood" rgba="0.55 0.38 0.22 1"/>
    <material name="place_wood" rgba="0.35 0.45 0.30 1"/>
    <material name="object" rgba="0.85 0.25 0.15 1"/>
    <material name="target" rgba="0.1 0.9 0.2 0.5"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true" castshadow="true"/>
    <light name="fill" pos="2 -2 3" dir="-0.5 0.5 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <!-- priority 1: the floor's own friction (SceneConfig.floor_friction) is its contacts' friction; at equal
         priority MuJoCo takes the larger of the two geoms', and the feet's 1.0 hid any floor below it -->
    <geom name="floor" type="plane" size="0 0 0.05" material="floor" contype="1" conaffinity="14" condim="3"
          priority="1"/>
    <camera name="overview" pos="0.3 -3.2 1.7" xyaxes="0.987 -0.159 0 0.053 0.326 0.944"/>
    <!-- behind the robot's left shoulder, looking at both tables: the capstone's view -->
    <camera name="capstone" pos="-1.0 2.1 1.7" xyaxes="-0.829 -0.559 0 0.190 -0.281 0.941" fovy="50"/>

    <body name="pick_table">
      <geom name="pick_table_top" type="box" size="0.1 0.1 0.01" material="wood" contype="1" conaffinity="14"/>
      <geom name="pick_table_base" type="box" size="0.1 0.1 0.1" material="wood" contype="0" conaffinity="0"/>
    </body>
    <body name="place_table">
      <geom name="place_table_top" type="box" size="0.1 0.1 0.01" material="place_wood" contype="1" conaffinity="14"/>
      <geom name="place_table_base" type="box" size="0.1 0.1 0.1" material="place_wood" contype="0" conaffinity="0"/>
      <site name="place_target" type="cylinder" size="0.03 0.001" material="target"/>
    </body>
    <body name="object">
      <freejoint name="object_joint"/>
      <geom name="object_geom" type="box" size="0.03 0.03 0.03" mass="0.5" material="object" contype="4" conaffinity="8"
            condim="4"/>
    </body>
  </worldbody>
  <equality>
    <!-- Rigid grasp, toggled by the state machine; the relative pose is captured when it engages. -->
    <weld name="grasp" body1="left_rubber_hand" body2="object" active="false"/>
  </equality>
</mujoco>
