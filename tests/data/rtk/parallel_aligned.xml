<?xml version="1.0"?>
<!DOCTYPE RTKGEOMETRY>
<RTKThreeDCircularGeometry version="3">
    <SourceToIsocenterDistance>200</SourceToIsocenterDistance>
  <Projection>
    <GantryAngle>9.73161483836916</GantryAngle>
    <Matrix>
         0.98561034945868                   0  -0.169033248326883                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>75.0254720501639</GantryAngle>
    <Matrix>
        0.258389596791462                   0  -0.966040794309405                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>104.210947420358</GantryAngle>
    <Matrix>
       -0.245492611897705                   0  -0.969398461677984                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>194.468279375269</GantryAngle>
    <Matrix>
       -0.968286109716749                   0   0.249843970768964                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>252.58275324817</GantryAngle>
    <Matrix>
        -0.29932801707072                   0   0.954150270238662                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>348.106645594364</GantryAngle>
    <Matrix>
        0.978532895628185                   0   0.206090689196575                   0
                        0                   1                   0                   0
                        0                   0                   0                   1
    </Matrix>
  </Projection>
</RTKThreeDCircularGeometry>
