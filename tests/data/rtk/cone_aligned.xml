<?xml version="1.0"?>
<!DOCTYPE RTKGEOMETRY>
<RTKThreeDCircularGeometry version="3">
    <SourceToIsocenterDistance>100</SourceToIsocenterDistance>
    <SourceToDetectorDistance>200</SourceToDetectorDistance>
  <Projection>
    <GantryAngle>9.34042612132916</GantryAngle>
    <Matrix>
        -197.348289628127                   0    32.4600151086379                   0
                        0                -200                   0                   0
        0.162300075543189                   0   0.986741448140634                -100
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>78.4917252287009</GantryAngle>
    <Matrix>
        -39.9018910054308                   0    195.979180256962                   0
                        0                -200                   0                   0
        0.979895901284809                   0   0.199509455027154                -100
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>104.682305981025</GantryAngle>
    <Matrix>
         50.6918443872836                   0    193.469214379486                   0
                        0                -200                   0                   0
        0.967346071897429                   0  -0.253459221936418                -100
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>196.4276413222</GantryAngle>
    <Matrix>
         191.835530466555                   0   -56.5608455613542                   0
                        0                -200                   0                   0
       -0.282804227806771                   0  -0.959177652332776                -100
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>251.54469488093</GantryAngle>
    <Matrix>
         63.3129596839166                   0   -189.714177477759                   0
                        0                -200                   0                   0
       -0.948570887388796                   0  -0.316564798419583                -100
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>347.8105831265</GantryAngle>
    <Matrix>
         -195.49098230008                   0   -42.2288507936213                   0
                        0                -200                   0                   0
       -0.211144253968107                   0   0.977454911500398                -100
    </Matrix>
  </Projection>
</RTKThreeDCircularGeometry>
