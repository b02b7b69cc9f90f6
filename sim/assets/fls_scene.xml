<!-- Underwater debris scene for the forward-looking sonar simulator.

  Everything is placed kinematically (mocap bodies); nothing is simulated dynamically.
  Geom groups: 2 visual, 3 collision, 4 sonar-visible (what the ray caster sees; show group 4
  in a viewer to see the debris). Every debris body is named "debris/<dataset folder name>" and
  is modelled in its upright ("standing") pose with its base near z = 0; the sideways pose is a
  90 degree roll applied at placement. Acoustic reflectivities live in sim/catalogue.py, not here.
  Sizes are in metres and follow typical real items (a 330 ml can, a 0.75 l wine bottle, ...).
-->
<mujoco model="fls_debris_scene">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 0"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/>
    <rgba haze="0.05 0.15 0.2 1"/>
  </visual>

  <default>
    <default class="fls">
      <geom contype="0" conaffinity="0"/>
      <default class="visual">
        <geom group="2"/>
      </default>
      <default class="collision">
        <geom group="3" rgba="1 0 0 0.3"/>
      </default>
      <default class="sonar">
        <geom group="4"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="sand" type="2d" builtin="flat" rgb1="0.76 0.7 0.5" mark="random" random="0.2"
      markrgb="0.6 0.55 0.4" width="256" height="256"/>
    <material name="sand" texture="sand" texrepeat="20 20"/>
    <material name="hull" rgba="0.95 0.75 0.1 1"/>
    <material name="metal" rgba="0.7 0.72 0.75 1" specular="0.8"/>
    <material name="brown_glass" rgba="0.45 0.25 0.1 0.8"/>
    <material name="clear_glass" rgba="0.8 0.9 0.85 0.6"/>
    <material name="plastic" rgba="0.2 0.5 0.9 1"/>
    <material name="rubber" rgba="0.1 0.1 0.1 1"/>
    <material name="carton" rgba="0.9 0.9 0.8 1"/>
    <material name="platform" rgba="0.5 0.5 0.5 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 8" dir="0 0 -1" directional="true"/>
    <geom name="seafloor" class="sonar" type="plane" size="30 30 0.1" material="sand"/>

    <body name="uuv" mocap="true" pos="-3 0 1.2" childclass="fls">
      <geom name="uuv_hull" class="visual" type="capsule" fromto="-0.9 0 0 0.3 0 0" size="0.12" material="hull"/>
      <geom class="visual" type="box" pos="-0.9 0 0" size="0.02 0.2 0.02" material="hull"/>
      <geom class="collision" type="capsule" fromto="-0.9 0 0 0.3 0 0" size="0.13"/>
      <!-- The sonar head under the nose; sim.physics sets the mount's tilt from its argument. -->
      <body name="sonar_mount" pos="0.35 0 -0.1">
        <geom class="visual" type="box" size="0.04 0.05 0.04" material="metal"/>
        <site name="sonar" pos="0.045 0 0" size="0.01"/>
      </body>
    </body>

    <body name="debris/brown-glass-bottle" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.031 0.075" pos="0 0 0.075" material="brown_glass"/>
      <geom class="sonar" type="ellipsoid" size="0.031 0.031 0.025" pos="0 0 0.15" material="brown_glass"/>
      <geom class="sonar" type="cylinder" size="0.013 0.035" pos="0 0 0.19" material="brown_glass"/>
    </body>

    <body name="debris/can" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.033 0.061" pos="0 0 0.061" material="metal"/>
    </body>

    <body name="debris/drink-carton" mocap="true" childclass="fls">
      <geom class="sonar" type="box" size="0.035 0.0475 0.0975" pos="0 0 0.0975" material="carton"/>
      <geom class="sonar" type="box" size="0.035 0.004 0.01" pos="0 0 0.205" material="carton"/>
    </body>

    <body name="debris/drink-sachet" mocap="true" childclass="fls">
      <geom class="sonar" type="ellipsoid" size="0.06 0.012 0.09" pos="0 0 0.09" material="plastic"/>
      <geom class="sonar" type="box" size="0.06 0.002 0.01" pos="0 0 0.185" material="plastic"/>
    </body>

    <body name="debris/glass-bottle" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.037 0.1" pos="0 0 0.1" material="clear_glass"/>
      <geom class="sonar" type="ellipsoid" size="0.037 0.037 0.035" pos="0 0 0.2" material="clear_glass"/>
      <geom class="sonar" type="cylinder" size="0.014 0.045" pos="0 0 0.255" material="clear_glass"/>
    </body>

    <body name="debris/glass-jar" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.045 0.06" pos="0 0 0.06" material="clear_glass"/>
      <geom class="sonar" type="cylinder" size="0.042 0.008" pos="0 0 0.128" material="metal"/>
    </body>

    <!-- Car tyre, upright (axis along y): a ring of 24 capsules, 0.64 m across, 0.2 m wide (the real
         frames show it lying flat, i.e. the sideways pose). -->
    <body name="debris/large-tire" mocap="true" childclass="fls">
      <geom class="sonar" type="capsule" fromto="0.260 -0.04 0.320 0.260 0.04 0.320" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.251 -0.04 0.387 0.251 0.04 0.387" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.225 -0.04 0.450 0.225 0.04 0.450" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.184 -0.04 0.504 0.184 0.04 0.504" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.130 -0.04 0.545 0.130 0.04 0.545" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.067 -0.04 0.571 0.067 0.04 0.571" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.000 -0.04 0.580 0.000 0.04 0.580" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.067 -0.04 0.571 -0.067 0.04 0.571" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.130 -0.04 0.545 -0.130 0.04 0.545" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.184 -0.04 0.504 -0.184 0.04 0.504" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.225 -0.04 0.450 -0.225 0.04 0.450" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.251 -0.04 0.387 -0.251 0.04 0.387" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.260 -0.04 0.320 -0.260 0.04 0.320" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.251 -0.04 0.253 -0.251 0.04 0.253" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.225 -0.04 0.190 -0.225 0.04 0.190" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.184 -0.04 0.136 -0.184 0.04 0.136" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.130 -0.04 0.095 -0.130 0.04 0.095" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.067 -0.04 0.069 -0.067 0.04 0.069" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.000 -0.04 0.060 -0.000 0.04 0.060" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.067 -0.04 0.069 0.067 0.04 0.069" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.130 -0.04 0.095 0.130 0.04 0.095" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.184 -0.04 0.136 0.184 0.04 0.136" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.225 -0.04 0.190 0.225 0.04 0.190" size="0.06" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.251 -0.04 0.253 0.251 0.04 0.253" size="0.06" material="rubber"/>
    </body>

    <body name="debris/metal-bottle" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.036 0.11" pos="0 0 0.11" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.02 0.02" pos="0 0 0.24" material="metal"/>
    </body>

    <body name="debris/metal-box" mocap="true" childclass="fls">
      <geom class="sonar" type="box" size="0.1 0.075 0.04" pos="0 0 0.04" material="metal"/>
      <geom class="sonar" type="box" size="0.102 0.077 0.006" pos="0 0 0.074" material="metal"/>
    </body>

    <!-- 5 l jerrycan with a handle and a spout. -->
    <body name="debris/plastic-bidon" mocap="true" childclass="fls">
      <geom class="sonar" type="box" size="0.09 0.06 0.14" pos="0 0 0.14" material="plastic"/>
      <geom class="sonar" type="cylinder" size="0.02 0.02" pos="0.05 0 0.3" material="plastic"/>
      <geom class="sonar" type="capsule" fromto="-0.07 0 0.3 0.0 0 0.3" size="0.012" material="plastic"/>
    </body>

    <body name="debris/plastic-bottle" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.045 0.11" pos="0 0 0.11" material="plastic"/>
      <geom class="sonar" type="ellipsoid" size="0.045 0.045 0.05" pos="0 0 0.22" material="plastic"/>
      <geom class="sonar" type="cylinder" size="0.014 0.02" pos="0 0 0.285" material="plastic"/>
    </body>

    <!-- 63 mm PVC pipe, 0.3 m long (the real crops, 35 beam widths at about 2.4 m, hold about 0.33 m). -->
    <body name="debris/plastic-pipe" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.032 0.15" pos="0 0 0.15" material="plastic"/>
    </body>

    <!-- Three-blade outboard propeller lying flat: hub and pitched blades. -->
    <body name="debris/plastic-propeller" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.03 0.03" pos="0 0 0.03" material="plastic"/>
      <geom class="sonar" type="box" size="0.06 0.04 0.004" pos="0.09 0.000 0.03" quat="0.9659 0.2588 0 0" material="plastic"/>
      <geom class="sonar" type="box" size="0.06 0.04 0.004" pos="-0.045 0.078 0.03" quat="0.4830 0.1294 0.2241 0.8365" material="plastic"/>
      <geom class="sonar" type="box" size="0.06 0.04 0.004" pos="-0.045 -0.078 0.03" quat="-0.4830 -0.1294 0.2241 0.8365" material="plastic"/>
    </body>

    <!-- Round-bellied flask. -->
    <body name="debris/potion-glass-bottle" mocap="true" childclass="fls">
      <geom class="sonar" type="sphere" size="0.045" pos="0 0 0.045" material="clear_glass"/>
      <geom class="sonar" type="cylinder" size="0.012 0.025" pos="0 0 0.11" material="clear_glass"/>
    </body>

    <!-- The turntable the real data was recorded on: a square plate on a low base, with a hub and two
      bolt heads at its centre (the empty plate's few glints). sim.physics resizes the plate and moves
      it to the appearance's height (sim/appearance.py: plate_side_m, plate_top_m); the plate's top
      is what objects rest on. -->
    <body name="debris/rotating-platform" mocap="true" childclass="fls">
      <geom name="platform_plate" class="sonar" type="box" size="0.22 0.22 0.005" pos="0 0 0.025" material="platform"/>
      <geom name="platform_base" class="sonar" type="cylinder" size="0.08 0.01" pos="0 0 0.01" material="platform"/>
      <geom class="sonar" type="cylinder" size="0.02 0.003" pos="0 0 0.033" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.008 0.004" pos="0.06 0.03 0.034" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.008 0.004" pos="-0.05 -0.05 0.034" material="metal"/>
    </body>

    <!-- Wheelbarrow wheel lying flat (the real "standing" frames show the same ring at every aspect):
         a tyre of 20 vertical capsules 0.26 m across, a thin steel rim disc and a hub. -->
    <body name="debris/small-tire" mocap="true" childclass="fls">
      <geom class="sonar" type="capsule" fromto="0.100 0.000 0.030 0.100 0.000 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.095 0.031 0.030 0.095 0.031 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.081 0.059 0.030 0.081 0.059 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.059 0.081 0.030 0.059 0.081 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.031 0.095 0.030 0.031 0.095 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.000 0.100 0.030 0.000 0.100 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.031 0.095 0.030 -0.031 0.095 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.059 0.081 0.030 -0.059 0.081 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.081 0.059 0.030 -0.081 0.059 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.095 0.031 0.030 -0.095 0.031 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.100 0.000 0.030 -0.100 0.000 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.095 -0.031 0.030 -0.095 -0.031 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.081 -0.059 0.030 -0.081 -0.059 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.059 -0.081 0.030 -0.059 -0.081 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.031 -0.095 0.030 -0.031 -0.095 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="-0.000 -0.100 0.030 -0.000 -0.100 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.031 -0.095 0.030 0.031 -0.095 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.059 -0.081 0.030 0.059 -0.081 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.081 -0.059 0.030 0.081 -0.059 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="capsule" fromto="0.095 -0.031 0.030 0.095 -0.031 0.060" size="0.03" material="rubber"/>
      <geom class="sonar" type="cylinder" size="0.075 0.003" pos="0 0 0.045" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.025 0.04" pos="0 0 0.045" material="metal"/>
    </body>

    <!-- Upright valve: a round body with two side ports, a bonnet, a 0.15 m stem and a cross handle of
         two 0.36 m bars on top (the real frames show a narrow upright body that looks the same from
         every side and, nearer in range, the handle as an X that turns with the turntable). -->
    <body name="debris/valve" mocap="true" childclass="fls">
      <geom class="sonar" type="cylinder" size="0.05 0.06" pos="0 0 0.06" material="metal"/>
      <geom class="sonar" type="cylinder" fromto="-0.08 0 0.06 0.08 0 0.06" size="0.025" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.03 0.03" pos="0 0 0.15" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.012 0.075" pos="0 0 0.255" material="metal"/>
      <geom class="sonar" type="box" size="0.18 0.01 0.008" pos="0 0 0.33" euler="0 0 45" material="metal"/>
      <geom class="sonar" type="box" size="0.18 0.01 0.008" pos="0 0 0.33" euler="0 0 135" material="metal"/>
    </body>

    <!-- Adjustable wrench lying flat, 0.3 m long: a 3.6 cm wide shaft and broad heads. -->
    <body name="debris/wrench" mocap="true" childclass="fls">
      <geom class="sonar" type="box" size="0.11 0.018 0.007" pos="0 0 0.007" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.035 0.008" pos="0.125 0 0.008" material="metal"/>
      <geom class="sonar" type="cylinder" size="0.028 0.006" pos="-0.125 0 0.006" material="metal"/>
    </body>
  </worldbody>
</mujoco>
