<!-- DRACO 3 (UT Austin HCRL) for mjx_draco.
     Written for this project from the robot's published numbers (masses, CoM, full inertia tensors,
     joint origins/axes/limits and effort limits of the URDF used by Bang et al. 2024; see
     docs/MODEL.md). Primitive geometry only: the two soles are boxes and are the only colliding
     geoms (explicit contact pairs with the floor); everything else is visual.
     Rolling-contact knee: two hinges per leg (proximal jp, distal jd) tied by a joint equality
     q_jp = q_jd; only jd is actuated. 25 torque motors with the URDF effort limits, except the knee:
     the knee actuator's limit is 81.7 N m on the total knee angle q_jp + q_jd = 2 q_jd, i.e. 163.4 N m on
     the reduced knee coordinate that the jd motor drives (the URDF's 40.85 per half joint cannot hold
     the crouch).
     Frames kept as sites: torso_com (torso orientation task), imu, l/r_foot_contact (sole centres,
     on the bottom face of the sole box). -->
<mujoco model="draco3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00175" gravity="0 0 -9.81" integrator="Euler" solver="Newton" iterations="3"
          ls_iterations="5" cone="pyramidal" jacobian="dense">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="4M"/>
  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>
  <default>
    <joint limited="true" damping="0.01" armature="0.01" frictionloss="0"/>
    <geom contype="0" conaffinity="0" condim="3" group="1"/>
    <equality solref="0.0035 1" solimp="0.99 0.999 0.0001"/>
    <default class="visual">
      <geom group="2" rgba="0.75 0.75 0.8 1" density="0"/>
    </default>
    <default class="foot">
      <geom type="box" size="0.11 0.046006 0.00225075" rgba="0.9 0.55 0.2 1" friction="1.0 0.005 0.0001"
            solref="0.005 1" solimp="0.95 0.99 0.001"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.3 0.35" rgb2="0.35 0.4 0.45" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" friction="1.0 0.005 0.0001"/>
    <body name="torso_link" pos="0 0 0.8035">
      <freejoint name="root"/>
      <camera name="track" pos="0.4 -2.6 0.3" xyaxes="1 0 0 0 0.1 1" mode="trackcom"/>
      <geom class="visual" type="box" size="0.061 0.0955 0.17875" pos="-0.005 0 0.08375"/>
      <inertial pos="-0.031658 -3.865e-05 0.12519" mass="7.856" fullinertia="0.17851735 0.181767801 0.03714731 -1.8968e-05 0.028376527 -5.0398e-05"/>
      <site name="torso_com" pos="-0.031658 -3.865e-05 0.12519"/>
      <body name="neck_pitch_link" pos="-0.0025 0 0.352">
        <joint name="neck_pitch" axis="0 1 0" range="-0.523599 1.309"/>
        <inertial pos="0.0133603 -0.00105814 0.05" mass="1.394979" fullinertia="0.0026526 0.0021817 0.00312442 -2.37226e-05 -0.000179286 -0.0001085488"/>
        <geom class="visual" type="sphere" size="0.09" pos="0.02 0 0.08"/>
      </body>
      <body name="l_shoulder_fe_link" pos="-0.05 0.156 0.2625" quat="0.965925797 0.258819153 0 0">
        <joint name="l_shoulder_fe" axis="0 1 0" range="-2.26893 0.698132"/>
        <inertial pos="-0.0825089 -0.0272215 0" mass="1.02127" fullinertia="0.003 0.002 0.002 0.000188 -0.0001077 -4.214e-07"/>
        <body name="l_shoulder_aa_link" pos="0 0 0" quat="0.965925797 -0.258819153 0 0">
          <joint name="l_shoulder_aa" axis="1 0 0" range="0 2.0944"/>
          <inertial pos="0.0189446 0.000135529 0.00688183" mass="0.880498" fullinertia="0.00104194 0.00190054 0.00224159 5.17675e-06 -0.000110264 6.87354e-06"/>
          <body name="l_shoulder_ie_link" pos="0 0 0">
            <joint name="l_shoulder_ie" axis="0 0 1" range="-1.55 1.55"/>
            <inertial pos="-0.00404627 0.029987 -0.137257" mass="1.21235" fullinertia="0.00490878 0.00459797 0.00207282 4.35994e-05 -6.63613e-05 3.61794e-05"/>
            <geom class="visual" type="capsule" size="0.035" fromto="0 0 0 0 0 -0.25"/>
            <body name="l_elbow_fe_link" pos="0 0 -0.25">
              <joint name="l_elbow_fe" axis="0 1 0" range="-2.094 0.0872665"/>
              <inertial pos="-0.0190443 0 -0.0633779" mass="0.990031" fullinertia="0.00220347 0.00297439 0.0021045 -2.91162e-08 -0.000310918 2.27665e-07"/>
              <body name="l_wrist_ps_link" pos="0 0 0">
                <joint name="l_wrist_ps" axis="0 0 1" range="-1.571 1.571"/>
                <inertial pos="0.000229308 0.0158433 -0.154" mass="0.64434" fullinertia="0.001 0.001 0.001 1.05504e-05 -5.41208e-06 4.65277e-05"/>
                <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.1578"/>
                <body name="l_wrist_pitch_link" pos="0 0 -0.1578">
                  <joint name="l_wrist_pitch" axis="0 1 0" range="-1.571 1.571"/>
                  <inertial pos="5.4498e-05 0.000382544 -0.061" mass="0.498" fullinertia="0.00091 0.0004228 0.00091 2.81199e-09 2.07385e-07 -5.81044e-06"/>  <!-- gripper (l_sake_gripper_link), rigidly mounted -->
                  <geom class="visual" type="box" size="0.03 0.05 0.06" pos="0 0 -0.08"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="r_shoulder_fe_link" pos="-0.05 -0.156 0.2625" quat="0.965925797 -0.258819153 0 0">
        <joint name="r_shoulder_fe" axis="0 1 0" range="-2.26893 0.698132"/>
        <inertial pos="-0.0825089 0.0272215 6.40505e-05" mass="1.02127" fullinertia="0.003 0.002 0.002 -0.000198378 3.31293e-05 -3.00004e-06"/>
        <body name="r_shoulder_aa_link" pos="0 0 0" quat="0.965925797 0.258819153 0 0">
          <joint name="r_shoulder_aa" axis="1 0 0" range="-2.0944 0"/>
          <inertial pos="0.0189446 0.000135529 0.00688183" mass="0.880498" fullinertia="0.00104194 0.00190054 0.00224159 5.17675e-06 -0.000110264 6.87354e-06"/>
          <body name="r_shoulder_ie_link" pos="0 0 0">
            <joint name="r_shoulder_ie" axis="0 0 1" range="-1.5 1.5"/>
            <inertial pos="-0.00404627 -0.029987 -0.137257" mass="1.21235" fullinertia="0.00490973 0.00459809 0.002074 -4.37742e-05 -6.62765e-05 -3.39569e-05"/>
            <geom class="visual" type="capsule" size="0.035" fromto="0 0 0 0 0 -0.25"/>
            <body name="r_elbow_fe_link" pos="0 0 -0.25">
              <joint name="r_elbow_fe" axis="0 1 0" range="-2.094 0.0872665"/>
              <inertial pos="-0.0190415 1.75896e-05 -0.0633849" mass="0.990031" fullinertia="0.00220407 0.00297478 0.00210481 -2.9063e-08 -0.000310786 2.27528e-07"/>
              <body name="r_wrist_ps_link" pos="0 0 0">
                <joint name="r_wrist_ps" axis="0 0 1" range="-1.571 1.571"/>
                <inertial pos="0.000229308 0.0158433 -0.154481" mass="0.64434" fullinertia="0.001 0.001 0.001 5.23851e-06 -4.22277e-06 3.40912e-05"/>
                <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 -0.1578"/>
                <body name="r_wrist_pitch_link" pos="0 0 -0.1578">
                  <joint name="r_wrist_pitch" axis="0 1 0" range="-1.571 1.571"/>
                  <inertial pos="5.4498e-05 0.000382544 -0.061" mass="0.498" fullinertia="0.00091 0.0004228 0.00091 2.81199e-09 2.07385e-07 -5.81044e-06"/>  <!-- gripper (r_sake_gripper_link), rigidly mounted -->
                  <geom class="visual" type="box" size="0.03 0.05 0.06" pos="0 0 -0.08"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="l_hip_ie_link" pos="0 0.06 -0.0893782" quat="0.965925797 0.258819153 0 0">
        <joint name="l_hip_ie" axis="0 0 1" range="-0.872665 0.872665"/>
        <inertial pos="-0.00363703 0.00531284 -0.0260463" mass="0.162" fullinertia="0.00013677063 0.0002293943 0.00019636211 -1.207781e-05 1.869536e-05 2.613639e-05"/>
        <body name="l_hip_aa_link" pos="0 0 -0.07" quat="0.965925797 -0.258819153 0 0">
          <joint name="l_hip_aa" axis="1 0 0" range="-0.261799 0.785398"/>
          <inertial pos="-0.000880455 0.00182239 -0.00110234" mass="0.912" fullinertia="0.00087008327 0.00086569602 0.00102381075 3.628214e-05 1.289916e-05 2.699886e-05"/>
          <body name="l_hip_fe_link" pos="0 0 0">
            <joint name="l_hip_fe" axis="0 1 0" range="-1.52716 0.523599"/>
            <inertial pos="0.00193727 -0.00408989 -0.1636" mass="5" fullinertia="0.06102151 0.067907577 0.014521809 -4.7486e-05 0.000578602 0.003610535"/>
            <geom class="visual" type="capsule" size="0.05" fromto="0 0 0 0 0 -0.324231"/>
            <body name="l_knee_fe_lp" pos="0 0 -0.324231">
              <joint name="l_knee_fe_jp" axis="0 1 0" range="-0.0872665 1.52716"/>
              <inertial pos="-7.68312e-09 0.0147631 -0.0260394" mass="0.211" fullinertia="0.00077897283 0.00044780329 0.00048480585 2.8e-10 2.8e-10 3.84258e-06"/>
              <geom class="visual" type="capsule" size="0.045" fromto="0 0 0 0 0 -0.1117386"/>
              <body name="l_knee_adj_link" pos="0 0 -0.0557693">
                <inertial pos="0.00907506 -0.006495 -0.017049" mass="0.156" fullinertia="0.0004612405 0.0002523969 0.00034240347 2.074097e-05 -2.260628e-05 3.606734e-05"/>
              </body>
              <body name="l_knee_fe_ld" pos="0 0 -0.1117386">
                <joint name="l_knee_fe_jd" axis="0 1 0" range="-0.0872665 1.52716"/>
                <inertial pos="0.00588785 0.0041898 -0.0805522" mass="2.5" fullinertia="0.00998675806 0.0112913889 0.00405498067 -0.00026473832 4.035627e-05 0.00072540626"/>
                <geom class="visual" type="capsule" size="0.045" fromto="0 0 0 0 0.00599 -0.248231"/>
                <body name="l_ankle_fe_link" pos="0 0.00599 -0.248231">
                  <joint name="l_ankle_fe" axis="0 1 0" range="-1.5708 1.0472"/>
                  <inertial pos="-0.000143954 0.0286126 -0.000732972" mass="0.172" fullinertia="8.352192e-05 5.443219e-05 9.529953e-05 -9.751e-08 2.33379e-06 6.8506e-07"/>
                  <body name="l_ankle_ie_link" pos="0 0 0">
                    <joint name="l_ankle_ie" axis="1 0 0" range="-0.523599 0.523599"/>
                    <inertial pos="-0.00051 -0.012552 -0.054344" mass="0.5917" fullinertia="0.001153713 0.001721464 0.000988325 1.229e-06 6.473e-06 0.00013494"/>
                    <geom name="l_foot" class="foot" pos="0 -0.008432 -0.08555025"/>
                    <site name="l_foot_contact" pos="0 -0.008432 -0.087801"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="r_hip_ie_link" pos="0 -0.06 -0.0893782" quat="0.965925797 -0.258819153 0 0">
        <joint name="r_hip_ie" axis="0 0 1" range="-0.872665 0.872665"/>
        <inertial pos="-0.00363703 -0.00531284 -0.0260652" mass="0.162" fullinertia="0.00013677063 0.0002293943 0.00019636211 1.207781e-05 1.869536e-05 -2.613639e-05"/>
        <body name="r_hip_aa_link" pos="0 0 -0.07" quat="0.965925797 0.258819153 0 0">
          <joint name="r_hip_aa" axis="1 0 0" range="-0.785398 0.261799"/>
          <inertial pos="-0.000880446 -0.00180849 -0.00110234" mass="0.912" fullinertia="0.00087008327 0.00086569602 0.00102381075 -3.628214e-05 1.289916e-05 -2.699886e-05"/>
          <body name="r_hip_fe_link" pos="0 0 0">
            <joint name="r_hip_fe" axis="0 1 0" range="-1.52716 0.523599"/>
            <inertial pos="0.00193727 0.00408989 -0.1636" mass="5" fullinertia="0.06102151 0.067907577 0.014521809 4.7486e-05 0.000578602 -0.003610535"/>
            <geom class="visual" type="capsule" size="0.05" fromto="0 0 0 0 0 -0.324231"/>
            <body name="r_knee_fe_lp" pos="0 0 -0.324231">
              <joint name="r_knee_fe_jp" axis="0 1 0" range="-0.0872665 1.52716"/>
              <inertial pos="4.68497e-09 -0.0147631 -0.0260394" mass="0.211" fullinertia="0.00077897283 0.00044780329 0.00048480585 2.8e-10 -2.8e-10 -3.84258e-06"/>
              <geom class="visual" type="capsule" size="0.045" fromto="0 0 0 0 0 -0.1117386"/>
              <body name="r_knee_adj_link" pos="0 0 -0.0557693">
                <inertial pos="0.00907522 0.00649535 -0.0170486" mass="0.156" fullinertia="0.0004612405 0.0002523969 0.00034240347 -2.074097e-05 -2.260628e-05 -3.606734e-05"/>
              </body>
              <body name="r_knee_fe_ld" pos="0 0 -0.1117386">
                <joint name="r_knee_fe_jd" axis="0 1 0" range="-0.0872665 1.52716"/>
                <inertial pos="0.00590237 -0.00420298 -0.0805676" mass="2.5" fullinertia="0.00998675806 0.0112913889 0.00405498067 0.00026473832 4.035627e-05 -0.00072540626"/>
                <geom class="visual" type="capsule" size="0.045" fromto="0 0 0 0 -0.006 -0.248231"/>
                <body name="r_ankle_fe_link" pos="0 -0.006 -0.248231">
                  <joint name="r_ankle_fe" axis="0 1 0" range="-1.5708 1.0472"/>
                  <inertial pos="-0.00026965 -0.0286127 -0.000732675" mass="0.172" fullinertia="8.352192e-05 5.443219e-05 9.529953e-05 9.751e-08 2.33379e-06 -6.8506e-07"/>
                  <body name="r_ankle_ie_link" pos="0 0 0">
                    <joint name="r_ankle_ie" axis="1 0 0" range="-0.523599 0.523599"/>
                    <inertial pos="-0.00051 0.012552 -0.054344" mass="0.5917" fullinertia="0.001153713 0.001721464 0.000988325 -1.229e-06 6.473e-06 -0.00013494"/>
                    <geom name="r_foot" class="foot" pos="0 0.008432 -0.08555025"/>
                    <site name="r_foot_contact" pos="0 0.008432 -0.087801"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <site name="imu" pos="0 0 -0.09"/>
    </body>
  </worldbody>
  <contact>
    <pair name="l_foot_floor" geom1="l_foot" geom2="floor"/>
    <pair name="r_foot_floor" geom1="r_foot" geom2="floor"/>
  </contact>
  <equality>
    <joint name="l_knee_rolling" joint1="l_knee_fe_jp" joint2="l_knee_fe_jd" polycoef="0 1 0 0 0"/>
    <joint name="r_knee_rolling" joint1="r_knee_fe_jp" joint2="r_knee_fe_jd" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <motor name="neck_pitch" joint="neck_pitch" ctrlrange="-8.8 8.8"/>
    <motor name="l_shoulder_fe" joint="l_shoulder_fe" ctrlrange="-18 18"/>
    <motor name="l_shoulder_aa" joint="l_shoulder_aa" ctrlrange="-18 18"/>
    <motor name="l_shoulder_ie" joint="l_shoulder_ie" ctrlrange="-18 18"/>
    <motor name="l_elbow_fe" joint="l_elbow_fe" ctrlrange="-10 10"/>
    <motor name="l_wrist_ps" joint="l_wrist_ps" ctrlrange="-12 12"/>
    <motor name="l_wrist_pitch" joint="l_wrist_pitch" ctrlrange="-8.8 8.8"/>
    <motor name="r_shoulder_fe" joint="r_shoulder_fe" ctrlrange="-18 18"/>
    <motor name="r_shoulder_aa" joint="r_shoulder_aa" ctrlrange="-18 18"/>
    <motor name="r_shoulder_ie" joint="r_shoulder_ie" ctrlrange="-18 18"/>
    <motor name="r_elbow_fe" joint="r_elbow_fe" ctrlrange="-10 10"/>
    <motor name="r_wrist_ps" joint="r_wrist_ps" ctrlrange="-12 12"/>
    <motor name="r_wrist_pitch" joint="r_wrist_pitch" ctrlrange="-8.8 8.8"/>
    <motor name="l_hip_ie" joint="l_hip_ie" ctrlrange="-44 44"/>
    <motor name="l_hip_aa" joint="l_hip_aa" ctrlrange="-56 56"/>
    <motor name="l_hip_fe" joint="l_hip_fe" ctrlrange="-59.6 59.6"/>
    <motor name="l_knee_fe_jd" joint="l_knee_fe_jd" ctrlrange="-163.4 163.4"/>
    <motor name="l_ankle_fe" joint="l_ankle_fe" ctrlrange="-44 44"/>
    <motor name="l_ankle_ie" joint="l_ankle_ie" ctrlrange="-30 30"/>
    <motor name="r_hip_ie" joint="r_hip_ie" ctrlrange="-44 44"/>
    <motor name="r_hip_aa" joint="r_hip_aa" ctrlrange="-56 56"/>
    <motor name="r_hip_fe" joint="r_hip_fe" ctrlrange="-59.6 59.6"/>
    <motor name="r_knee_fe_jd" joint="r_knee_fe_jd" ctrlrange="-163.4 163.4"/>
    <motor name="r_ankle_fe" joint="r_ankle_fe" ctrlrange="-44 44"/>
    <motor name="r_ankle_ie" joint="r_ankle_ie" ctrlrange="-30 30"/>
  </actuator>
  <sensor>
    <framequat name="torso_quat" objtype="site" objname="imu"/>
    <gyro name="torso_gyro" site="imu"/>
    <velocimeter name="torso_linvel" site="imu"/>
    <accelerometer name="torso_acc" site="imu"/>
    <framepos name="l_foot_pos" objtype="site" objname="l_foot_contact"/>
    <framepos name="r_foot_pos" objtype="site" objname="r_foot_contact"/>
    <contact name="l_foot_contact" geom1="l_foot" geom2="floor" num="1" data="found" reduce="mindist"/>
    <contact name="r_foot_contact" geom1="r_foot" geom2="floor" num="1" data="found" reduce="mindist"/>
  </sensor>
</mujoco>
