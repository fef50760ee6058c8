<?xml version="1.0"?>
<!-- Franka Emika Panda, kinematics from Franka's published modified-DH table
     (a_{i-1}, d_i, alpha_{i-1}; flange d = 0.107) and joint limits; joint i origin
     xyz = (a, -d sin(alpha), d cos(alpha)), rpy = (alpha, 0, 0), axis z.
     Inertials: masses, centres of mass and principal moments (diagonal only) from
     Gaz et al., "Dynamic identification of the Franka Emika Panda robot", RA-L 2019
     (links 1-7; link0 from franka_description).
     Collision geometry: one capsule per link and one for the hand with its fingers fully
     open (a <cylinder radius length> is read by mnn-torch as the capsule of that radius and
     length), fitted to franka_description's collision meshes as shipped in example-robot-data
     6.0.0 (docs/collision.md gives the fit and its coverage). The hand (panda_hand, fixed to
     the flange turned by -pi/4 as in franka_description) carries geometry only.
     Written for mnn-torch; no mesh files. Tip: panda_link8 (the flange). -->
<robot name="panda">
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.041018 -0.00014 0.049974" rpy="0 0 0"/>
      <mass value="0.629769"/>
      <inertia ixx="0.00315" ixy="0" ixz="0" iyy="0.00388" iyz="0" izz="0.004285"/>
    </inertial>
    <collision>
      <origin xyz="-0.02839284302 -5.257995155e-05 0.0333736088" rpy="0 1.004800432 0.001679108761"/>
      <geometry>
        <cylinder radius="0.1044264494" length="0.06713385678"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link1">
    <inertial>
      <origin xyz="0.003875 0.002081 -0.04762" rpy="0 0 0"/>
      <mass value="4.970684"/>
      <inertia ixx="0.70337" ixy="0" ixz="0" iyy="0.70661" iyz="0" izz="0.009117"/>
    </inertial>
    <collision>
      <origin xyz="2.738601862e-05 -0.02676983303 -0.06944911795" rpy="0 0.3621233271 -1.571608196"/>
      <geometry>
        <cylinder radius="0.07614927772" length="0.1502493099"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link2">
    <inertial>
      <origin xyz="-0.003141 -0.02872 0.003495" rpy="0 0 0"/>
      <mass value="0.646926"/>
      <inertia ixx="0.007962" ixy="0" ixz="0" iyy="0.02811" iyz="0" izz="0.025995"/>
    </inertial>
    <collision>
      <origin xyz="-7.418760534e-05 -0.07013124626 0.02677344556" rpy="0 1.213366803 1.570545129"/>
      <geometry>
        <cylinder radius="0.07607987984" length="0.1529098148"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link3">
    <inertial>
      <origin xyz="0.027518 0.039252 -0.066502" rpy="0 0 0"/>
      <mass value="3.228604"/>
      <inertia ixx="0.037242" ixy="0" ixz="0" iyy="0.036155" iyz="0" izz="0.01083"/>
    </inertial>
    <collision>
      <origin xyz="0.04162848703 0.02136584737 -0.03971656777" rpy="0 0.8581529929 0.4736257343"/>
      <geometry>
        <cylinder radius="0.06921625625" length="0.1227075112"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.05317 0.104419 0.027454" rpy="0 0 0"/>
      <mass value="3.587895"/>
      <inertia ixx="0.025853" ixy="0" ixz="0" iyy="0.019552" iyz="0" izz="0.028323"/>
    </inertial>
    <collision>
      <origin xyz="-0.04085772187 0.04145412386 0.02137671873" rpy="0 1.223629838 -0.7927615507"/>
      <geometry>
        <cylinder radius="0.06936950037" length="0.1239344285"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link5">
    <inertial>
      <origin xyz="-0.011953 0.041065 -0.038437" rpy="0 0 0"/>
      <mass value="1.225946"/>
      <inertia ixx="0.035549" ixy="0" ixz="0" iyy="0.029474" iyz="0" izz="0.008627"/>
    </inertial>
    <collision>
      <origin xyz="8.18830265e-05 0.03710130484 -0.1203819112" rpy="0 0.2134508919 1.574194003"/>
      <geometry>
        <cylinder radius="0.0672762839" length="0.2525512392"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link6">
    <inertial>
      <origin xyz="0.060149 -0.014117 -0.010517" rpy="0 0 0"/>
      <mass value="1.666555"/>
      <inertia ixx="0.001964" ixy="0" ixz="0" iyy="0.004354" iyz="0" izz="0.005433"/>
    </inertial>
    <collision>
      <origin xyz="0.05509299304 0.007879197219 0.002843151065" rpy="0 1.668044547 0.02727902909"/>
      <geometry>
        <cylinder radius="0.07499976495" length="0.06449620926"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link7">
    <inertial>
      <origin xyz="0.010517 -0.004252 0.061597" rpy="0 0 0"/>
      <mass value="0.735522"/>
      <inertia ixx="0.012516" ixy="0" ixz="0" iyy="0.010027" iyz="0" izz="0.004815"/>
    </inertial>
    <collision>
      <origin xyz="0.01389888122 0.01395524162 0.07700843872" rpy="0 1.432610037 0.7870094078"/>
      <geometry>
        <cylinder radius="0.04927314986" length="0.05434116095"/>
      </geometry>
    </collision>
  </link>
  <link name="panda_link8">
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87.0" velocity="2.175"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87.0" velocity="2.175"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87.0" velocity="2.175"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87.0" velocity="2.175"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12.0" velocity="2.61"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12.0" velocity="2.61"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12.0" velocity="2.61"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <link name="panda_hand">
    <collision>
      <origin xyz="0.0001061955846 -0.01161674687 0.04205914" rpy="0 1.548819379 1.568531013"/>
      <geometry>
        <cylinder radius="0.0713053984" length="0.09847560837"/>
      </geometry>
    </collision>
  </link>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>
</robot>
