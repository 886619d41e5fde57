<!-- Franka Emika Panda, written from the MuJoCo Menagerie model (panda.xml / mjx_panda.xml numbers; docs/panda.md).
     Collisions follow the simplified (MJX) variant: arm links are visual only, the hand carries a
     capsule that touches the table, and one box pad per finger touches the table and the objects.
     Gains are the simplified set, tuned for a 5 ms step. Contact bits: table and static fixtures
     contype 1 / conaffinity 1, movable objects 2 / 1, pads 1 / 3, hand capsule 0 / 1. -->
<mujocoinclude>
  <body name="link0" childclass="panda">
    <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974" fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
    <geom class="visual" type="cylinder" size="0.06 0.05" pos="0 0 0.05"/>
    <body name="link1" pos="0 0 0.333">
      <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762" fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
      <joint name="joint1" class="arm_big" range="-2.8973 2.8973"/>
      <geom class="visual" type="capsule" size="0.06 0.08" pos="0 0 -0.1"/>
      <body name="link2" quat="1 -1 0 0">
        <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495" fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
        <joint name="joint2" class="arm_big" range="-1.7628 1.7628"/>
        <geom class="visual" type="capsule" size="0.06 0.08" pos="0 -0.1 0" quat="1 1 0 0"/>
        <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
          <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502" fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
          <joint name="joint3" class="arm_big" range="-2.8973 2.8973"/>
          <geom class="visual" type="capsule" size="0.055 0.06" pos="0.04 0 -0.06"/>
          <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
            <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454" fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
            <joint name="joint4" class="arm_big" range="-3.0718 -0.0698"/>
            <geom class="visual" type="capsule" size="0.055 0.08" pos="-0.04 0.12 0" quat="1 1 0 0"/>
            <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
              <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437" fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
              <joint name="joint5" class="arm_small" range="-2.8973 2.8973"/>
              <geom class="visual" type="capsule" size="0.05 0.08" pos="0 0.04 -0.12"/>
              <body name="link6" quat="1 1 0 0">
                <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517" fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                <joint name="joint6" class="arm_small" range="-0.0175 3.7525"/>
                <geom class="visual" type="capsule" size="0.05 0.04" pos="0.06 0 0"/>
                <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                  <inertial mass="0.735522" pos="0.010517 -0.004252 0.061597" fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                  <joint name="joint7" class="arm_small" range="-2.8973 2.8973"/>
                  <geom class="visual" type="cylinder" size="0.045 0.03" pos="0 0 0.07"/>
                  <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                    <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                    <geom name="hand_capsule" type="capsule" size="0.04 0.06" pos="0 0 0.03" quat="1 1 0 0" contype="0" conaffinity="1" rgba="0.9 0.9 0.9 1"/>
                    <site name="tcp" pos="0 0 0.1034" size="0.005" rgba="1 0 0 1"/>
                    <camera name="wrist" pos="0.07 0 0.02" quat="0 1 0 0" fovy="70"/>
                    <body name="left_finger" pos="0 0 0.0584">
                      <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                      <joint name="finger_joint1" class="finger"/>
                      <geom name="left_finger_pad" class="pad" size="0.00875 0.0076 0.00825" pos="0 0.00758 0.04525"/>
                    </body>
                    <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                      <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                      <joint name="finger_joint2" class="finger"/>
                      <geom name="right_finger_pad" class="pad" size="0.00875 0.0076 0.00825" pos="0 0.00758 0.04525"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</mujocoinclude>
