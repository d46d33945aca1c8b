<?xml version="1.0"?>
<!--
  Skyweave UAV electric motor: JSBSim constant-power electric engine, 800 W
  shaft power at full throttle (shaft power = 800 W x throttle). Authored for
  Skyweave (Apache-2.0). 800 W with the 20 in propeller gives about 53 N static
  thrust and a maximum level speed of about 35 m/s for the 11 kg airframe (see
  aircraft/README.md); Beard and McLain's 12-cell / KV 145 motor gives about
  1.5 kW static with the same propeller, limited to about 6200 rpm.
-->
<electric_engine name="skyweave_motor800w">
  <power unit="WATTS"> 800.0 </power>
</electric_engine>
