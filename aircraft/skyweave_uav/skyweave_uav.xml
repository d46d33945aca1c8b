<?xml version="1.0"?>
<!--
  Skyweave UAV: an 11 kg electric fixed-wing UAV for the Skyweave SITL.
  Authored for Skyweave (Apache-2.0) from published parameters: the Aerosonde
  set of R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory and
  Practice" (Princeton, 2012) and their course code (mavsim_public,
  parameters/aerosonde_parameters.py). Only numbers were taken; the structure
  below is written for JSBSim from its documented XML format. Where Skyweave
  deviates from Beard (stall model, motor, surface limits, actuators) the file
  aircraft/README.md says so and why.

  Conventions (as Beard): delta_e > 0 trailing edge down (nose down),
  delta_a > 0 rolls right, delta_r > 0 yaws nose left. The normalised commands
  fcs/elevator|aileron|rudder-cmd-norm in [-1, 1] (plus the trim commands
  fcs/pitch|roll|yaw-trim-cmd-norm set by the JSBSim trimmer) map linearly to
  the surface ranges: elevator +-30 deg, aileron and rudder +-20 deg, through
  a first-order actuator (30 1/s) with a 5 rad/s rate limit.
  CG = aerodynamic reference point = thrust line = eyepoint: moments are about
  the CG and accelerations/a-pilot-* is the specific force at the CG.
-->
<fdm_config name="skyweave_uav" version="2.0" release="BETA">
  <fileheader>
    <author> Skyweave developers </author>
    <filecreationdate> 2026-12-14 </filecreationdate>
    <version> 1.0 </version>
    <description> 11 kg electric fixed-wing UAV (Aerosonde parameters, Beard and McLain) </description>
    <license licenseName="Apache-2.0" licenseURL="https://www.apache.org/licenses/LICENSE-2.0"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <location name="AERORP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="VRP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </metrics>

  <mass_balance>
    <!-- Beard and McLain: Jx 0.8244, Jy 1.135, Jz 1.759, Jxz 0.1204 kg m^2, m 11 kg -->
    <ixx unit="KG*M2"> 0.8244 </ixx>
    <iyy unit="KG*M2"> 1.135 </iyy>
    <izz unit="KG*M2"> 1.759 </izz>
    <ixz unit="KG*M2"> 0.1204 </ixz>
    <emptywt unit="KG"> 11.0 </emptywt>
    <location name="CG" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </mass_balance>

  <!-- Structure contacts only (the SITL always starts in the air); they keep a
       ground contact finite instead of passing through the terrain. -->
  <ground_reactions>
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"> <x> -0.6 </x> <y> 0.0 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WING">
      <location unit="M"> <x> 0.1 </x> <y> -1.4 </y> <z> -0.05 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WING">
      <location unit="M"> <x> 0.1 </x> <y> 1.4 </y> <z> -0.05 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="TAIL">
      <location unit="M"> <x> 1.2 </x> <y> 0.0 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 3000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 150 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <engine file="skyweave_motor800w">
      <thruster file="skyweave_prop20in">
        <location unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
  </propulsion>

  <flight_control name="skyweave_fcs">
    <channel name="elevator">
      <summer name="fcs/elevator-sum-norm">
        <input> fcs/elevator-cmd-norm </input>
        <input> fcs/pitch-trim-cmd-norm </input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <aerosurface_scale name="fcs/elevator-cmd-rad">
        <input> fcs/elevator-sum-norm </input>
        <range> <min> -0.5236 </min> <max> 0.5236 </max> </range>
      </aerosurface_scale>
      <actuator name="fcs/elevator-actuator">
        <input> fcs/elevator-cmd-rad </input>
        <lag> 30 </lag>
        <rate_limit> 5.0 </rate_limit>
        <clipto> <min> -0.5236 </min> <max> 0.5236 </max> </clipto>
        <output> fcs/elevator-pos-rad </output>
      </actuator>
    </channel>
    <channel name="aileron">
      <summer name="fcs/aileron-sum-norm">
        <input> fcs/aileron-cmd-norm </input>
        <input> fcs/roll-trim-cmd-norm </input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <aerosurface_scale name="fcs/aileron-cmd-rad">
        <input> fcs/aileron-sum-norm </input>
        <range> <min> -0.3491 </min> <max> 0.3491 </max> </range>
      </aerosurface_scale>
      <actuator name="fcs/aileron-actuator">
        <input> fcs/aileron-cmd-rad </input>
        <lag> 30 </lag>
        <rate_limit> 5.0 </rate_limit>
        <clipto> <min> -0.3491 </min> <max> 0.3491 </max> </clipto>
        <output> fcs/left-aileron-pos-rad </output>
      </actuator>
    </channel>
    <channel name="rudder">
      <summer name="fcs/rudder-sum-norm">
        <input> fcs/rudder-cmd-norm </input>
        <input> fcs/yaw-trim-cmd-norm </input>
        <clipto> <min> -1 </min> <max> 1 </max> </clipto>
      </summer>
      <aerosurface_scale name="fcs/rudder-cmd-rad">
        <input> fcs/rudder-sum-norm </input>
        <range> <min> -0.3491 </min> <max> 0.3491 </max> </range>
      </aerosurface_scale>
      <actuator name="fcs/rudder-actuator">
        <input> fcs/rudder-cmd-rad </input>
        <lag> 30 </lag>
        <rate_limit> 5.0 </rate_limit>
        <clipto> <min> -0.3491 </min> <max> 0.3491 </max> </clipto>
        <output> fcs/rudder-pos-rad </output>
      </actuator>
    </channel>
  </flight_control>

  <aerodynamics>
    <!-- angle-of-attack range the JSBSim trimmer may search (beyond C_L,max at 12.9 deg) -->
    <alphalimits unit="DEG"> <min> -10.0 </min> <max> 16.0 </max> </alphalimits>
    <!-- Lift and drag in the wind axes (JSBSim LIFT/DRAG/SIDE), moments in body axes.
         Non-dimensional rates: p_hat = p b/(2V) (aero/bi2vel), q_hat = q c/(2V) (aero/ci2vel). -->
    <axis name="LIFT">
      <function name="aero/force/lift_alpha">
        <description> C_L(alpha): C_L0 0.23 + C_L_alpha 5.61 alpha below the stall (Beard); Skyweave stall, C_L,max 1.40 at 0.225 rad </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
              -1.5708   0.0000
              -0.8000  -0.7200
              -0.5000  -0.7500
              -0.3500  -0.9500
              -0.2800  -1.1000
              -0.2500  -1.1725
              -0.2000  -0.8920
               0.0000   0.2300
               0.2000   1.3520
               0.2250   1.4000
               0.2500   1.3300
               0.2800   1.1500
               0.3500   1.0000
               0.5000   0.9500
               0.8000   0.7200
               1.5708   0.0000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/lift_q">
        <description> C_L_q 7.95 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> aero/ci2vel </property> <property> velocities/q-aero-rad_sec </property> <value> 7.95 </value> </product>
      </function>
      <function name="aero/force/lift_de">
        <description> C_L_delta_e 0.13 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> fcs/elevator-pos-rad </property> <value> 0.13 </value> </product>
      </function>
    </axis>

    <axis name="DRAG">
      <function name="aero/force/drag_polar">
        <description> Parabolic polar C_D0 0.043 + k C_L(alpha)^2, k = 1/(pi e AR), e 0.9, AR = b^2/S = 15.245: k 0.023200 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <sum>
            <value> 0.043 </value>
            <product>
              <value> 0.023200 </value>
              <pow>
                <table>
                  <independentVar lookup="row"> aero/alpha-rad </independentVar>
                  <tableData>
                    -1.5708   0.0000
                    -0.8000  -0.7200
                    -0.5000  -0.7500
                    -0.3500  -0.9500
                    -0.2800  -1.1000
                    -0.2500  -1.1725
                    -0.2000  -0.8920
                     0.0000   0.2300
                     0.2000   1.3520
                     0.2250   1.4000
                     0.2500   1.3300
                     0.2800   1.1500
                     0.3500   1.0000
                     0.5000   0.9500
                     0.8000   0.7200
                     1.5708   0.0000
                  </tableData>
                </table>
                <value> 2 </value>
              </pow>
            </product>
          </sum>
        </product>
      </function>
      <function name="aero/force/drag_stall">
        <description> Separated-flow drag beyond the stall, toward a flat plate (Skyweave) </description>
        <product>
          <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
              -1.5708   1.2000
              -0.8000   0.7500
              -0.5000   0.3500
              -0.3000   0.0600
              -0.2500   0.0000
               0.2250   0.0000
               0.3000   0.0800
               0.5000   0.3500
               0.8000   0.7500
               1.5708   1.2000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/drag_beta">
        <description> Sideslip drag 0.3 beta^2 (Skyweave; Beard has none) </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> aero/beta-rad </property> <property> aero/beta-rad </property> <value> 0.3 </value> </product>
      </function>
    </axis>

    <axis name="SIDE">
      <function name="aero/force/side_beta">
        <description> C_Y_beta -0.98 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> aero/beta-rad </property> <value> -0.98 </value> </product>
      </function>
      <function name="aero/force/side_da">
        <description> C_Y_delta_a 0.075 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> fcs/left-aileron-pos-rad </property> <value> 0.075 </value> </product>
      </function>
      <function name="aero/force/side_dr">
        <description> C_Y_delta_r 0.19 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> 
          <property> fcs/rudder-pos-rad </property> <value> 0.19 </value> </product>
      </function>
    </axis>

    <axis name="ROLL">
      <function name="aero/moment/roll_beta">
        <description> C_ell_beta -0.13 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/beta-rad </property> <value> -0.13 </value> </product>
      </function>
      <function name="aero/moment/roll_p">
        <description> C_ell_p -0.51 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property> <property> velocities/p-aero-rad_sec </property> <value> -0.51 </value> </product>
      </function>
      <function name="aero/moment/roll_r">
        <description> C_ell_r 0.25 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property> <property> velocities/r-aero-rad_sec </property> <value> 0.25 </value> </product>
      </function>
      <function name="aero/moment/roll_da">
        <description> C_ell_delta_a 0.17 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> fcs/left-aileron-pos-rad </property> <value> 0.17 </value> </product>
      </function>
      <function name="aero/moment/roll_dr">
        <description> C_ell_delta_r 0.0024 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> fcs/rudder-pos-rad </property> <value> 0.0024 </value> </product>
      </function>
    </axis>

    <axis name="PITCH">
      <function name="aero/moment/pitch_0">
        <description> C_m_0 0.0135 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/cbarw-ft </property>
           <value> 0.0135 </value> </product>
      </function>
      <function name="aero/moment/pitch_alpha">
        <description> C_m_alpha -2.74 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/cbarw-ft </property>
          <property> aero/alpha-rad </property> <value> -2.74 </value> </product>
      </function>
      <function name="aero/moment/pitch_q">
        <description> C_m_q -38.21 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/cbarw-ft </property>
          <property> aero/ci2vel </property> <property> velocities/q-aero-rad_sec </property> <value> -38.21 </value> </product>
      </function>
      <function name="aero/moment/pitch_de">
        <description> C_m_delta_e -0.99 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/cbarw-ft </property>
          <property> fcs/elevator-pos-rad </property> <value> -0.99 </value> </product>
      </function>
    </axis>

    <axis name="YAW">
      <function name="aero/moment/yaw_beta">
        <description> C_n_beta 0.073 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/beta-rad </property> <value> 0.073 </value> </product>
      </function>
      <function name="aero/moment/yaw_p">
        <description> C_n_p 0.069 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property> <property> velocities/p-aero-rad_sec </property> <value> 0.069 </value> </product>
      </function>
      <function name="aero/moment/yaw_r">
        <description> C_n_r -0.095 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property> <property> velocities/r-aero-rad_sec </property> <value> -0.095 </value> </product>
      </function>
      <function name="aero/moment/yaw_da">
        <description> C_n_delta_a -0.011 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> fcs/left-aileron-pos-rad </property> <value> -0.011 </value> </product>
      </function>
      <function name="aero/moment/yaw_dr">
        <description> C_n_delta_r -0.069 </description>
        <product> <property> aero/qbar-psf </property> <property> metrics/Sw-sqft </property> <property> metrics/bw-ft </property>
          <property> fcs/rudder-pos-rad </property> <value> -0.069 </value> </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
