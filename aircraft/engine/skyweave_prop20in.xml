<?xml version="1.0"?>
<!--
  Skyweave UAV propeller: fixed pitch, 2 blades, 20 in diameter.
  Authored for Skyweave (Apache-2.0). C_THRUST and C_POWER are tabulated from the
  quadratic fits of Beard and McLain's Aerosonde propeller data (mavsim_public,
  parameters/aerosonde_parameters.py: C_T = C_T0 + C_T1 J + C_T2 J^2 with
  C_T0 0.09357, C_T1 -0.06044, C_T2 -0.1079; C_Q = C_Q0 + C_Q1 J + C_Q2 J^2 with
  C_Q0 0.005230, C_Q1 0.004970, C_Q2 -0.01664), J = V/(n D), C_P = 2 pi C_Q.
  The table ends at J = 1.2 (JSBSim clamps beyond). ixx: two 40 g blades as
  rods about their centre plus hub/rotor, about 4e-3 kg m^2.
-->
<propeller name="skyweave_prop20in" version="1.0">
  <ixx unit="KG*M2"> 0.004 </ixx>
  <diameter unit="IN"> 20.0 </diameter>
  <numblades> 2 </numblades>
  <gearratio> 1.0 </gearratio>
  <constspeed> 0 </constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
      0.00   0.09357
      0.05   0.09028
      0.10   0.08645
      0.15   0.08208
      0.20   0.07717
      0.25   0.07172
      0.30   0.06573
      0.35   0.05920
      0.40   0.05213
      0.45   0.04452
      0.50   0.03638
      0.55   0.02769
      0.60   0.01846
      0.65   0.00870
      0.70  -0.00161
      0.75  -0.01245
      0.80  -0.02384
      0.85  -0.03576
      0.90  -0.04823
      0.95  -0.06123
      1.00  -0.07477
      1.05  -0.08885
      1.10  -0.10347
      1.15  -0.11863
      1.20  -0.13433
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
      0.00   0.03286
      0.05   0.03416
      0.10   0.03494
      0.15   0.03519
      0.20   0.03492
      0.25   0.03413
      0.30   0.03282
      0.35   0.03098
      0.40   0.02862
      0.45   0.02574
      0.50   0.02234
      0.55   0.01841
      0.60   0.01396
      0.65   0.00899
      0.70   0.00349
      0.75  -0.00253
      0.80  -0.00907
      0.85  -0.01613
      0.90  -0.02372
      0.95  -0.03183
      1.00  -0.04046
      1.05  -0.04962
      1.10  -0.05930
      1.15  -0.06950
      1.20  -0.08022
    </tableData>
  </table>
</propeller>
