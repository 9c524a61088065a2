<?xml version="1.0"?>
<!DOCTYPE RTKGEOMETRY>
<RTKThreeDCircularGeometry version="3">
  <Projection>
    <GantryAngle>6.8818867687577</GantryAngle>
    <SourceToIsocenterDistance>108.812844856481</SourceToIsocenterDistance>
    <SourceToDetectorDistance>190.594041262679</SourceToDetectorDistance>
    <SourceOffsetX>1.89468598401942</SourceOffsetX>
    <SourceOffsetY>-1.32555327525387</SourceOffsetY>
    <ProjectionOffsetX>4.54045373181173</ProjectionOffsetX>
    <ProjectionOffsetY>0.588677472586454</ProjectionOffsetY>
    <InPlaneAngle>355.179399646378</InPlaneAngle>
    <OutOfPlaneAngle>7.70411627186442</OutOfPlaneAngle>
    <Matrix>
        -188.608415854885    16.2268942356059    22.2854666541271    649.009374084822
        -19.1793979835267   -187.948939877286   -25.2408307349372   -44.3496622553609
        0.118741413320782  -0.134057379779951   0.983833876062985   -108.812844856481
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>78.6154343339096</GantryAngle>
    <SourceToIsocenterDistance>102.937861365419</SourceToIsocenterDistance>
    <SourceToDetectorDistance>193.311953332585</SourceToDetectorDistance>
    <SourceOffsetX>0.299290663127494</SourceOffsetX>
    <SourceOffsetY>-1.7217143193945</SourceOffsetY>
    <ProjectionOffsetX>-1.52398013459293</ProjectionOffsetX>
    <ProjectionOffsetY>-3.25731413751626</ProjectionOffsetY>
    <InPlaneAngle>4.52644730207933</InPlaneAngle>
    <OutOfPlaneAngle>353.180562865742</OutOfPlaneAngle>
    <Matrix>
        -34.4888393332734   -14.9316069163556    189.632282837075   -129.827133903982
         26.9383746483893   -191.163315499808   -10.1380543737322   -490.899319353413
        0.973388866757059   0.118740817081706   0.195996766381942   -102.937861365419
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>104.637751303675</GantryAngle>
    <SourceToIsocenterDistance>91.1647286956956</SourceToIsocenterDistance>
    <SourceToDetectorDistance>214.876093789445</SourceToDetectorDistance>
    <SourceOffsetX>-1.93319504338422</SourceOffsetX>
    <SourceOffsetY>-0.242376230978451</SourceOffsetY>
    <ProjectionOffsetX>-1.59945781310759</ProjectionOffsetX>
    <ProjectionOffsetY>-3.79122439439674</ProjectionOffsetY>
    <InPlaneAngle>355.621577270712</InPlaneAngle>
    <OutOfPlaneAngle>6.837095115445</OutOfPlaneAngle>
    <Matrix>
         55.7110994018213    16.3274740512093    206.885316195463   -384.972335401695
        -17.1230708334896   -213.147871387792    21.4269777052651   -375.610637740304
        0.960662331575947  -0.119046820992472  -0.250909822650789   -91.1647286956956
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>194.530572107973</GantryAngle>
    <SourceToIsocenterDistance>100.429716185026</SourceToIsocenterDistance>
    <SourceToDetectorDistance>219.66123531307</SourceToDetectorDistance>
    <SourceOffsetX>-1.94627461820718</SourceOffsetX>
    <SourceOffsetY>2.72778177298129</SourceOffsetY>
    <ProjectionOffsetX>-1.12818862873029</ProjectionOffsetX>
    <ProjectionOffsetY>3.29381192875322</ProjectionOffsetY>
    <InPlaneAngle>9.50532000222812</InPlaneAngle>
    <OutOfPlaneAngle>356.227648402108</OutOfPlaneAngle>
    <Matrix>
           209.3217285135   -36.2499056944876   -55.8756286158086   -345.360943155753
        -38.5488677604378   -216.213188529199   -4.14976985224782    656.034161813889
       -0.250352947123831  0.0657923979666148  -0.965916539995157   -100.429716185026
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>254.752380997113</GantryAngle>
    <SourceToIsocenterDistance>92.3505122985642</SourceToIsocenterDistance>
    <SourceToDetectorDistance>204.804709142726</SourceToDetectorDistance>
    <SourceOffsetX>-1.85504390186951</SourceOffsetX>
    <SourceOffsetY>-1.60897422712064</SourceOffsetY>
    <ProjectionOffsetX>1.96547430541195</ProjectionOffsetX>
    <ProjectionOffsetY>2.00835977237326</ProjectionOffsetY>
    <InPlaneAngle>5.59870979438362</InPlaneAngle>
    <OutOfPlaneAngle>352.054501590989</OutOfPlaneAngle>
    <Matrix>
         54.5907734612842   -20.3171458369061   -196.383874807351   -27.0949130809365
         -28.981792250808   -202.370991451062     12.809821596939    4.53714940469092
       -0.955536196755319    0.13823106325339  -0.260466408279873   -92.3505122985642
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>346.810506770987</GantryAngle>
    <SourceToIsocenterDistance>90.9757636633025</SourceToIsocenterDistance>
    <SourceToDetectorDistance>209.970802878827</SourceToDetectorDistance>
    <SourceOffsetX>0.351145656281123</SourceOffsetX>
    <SourceOffsetY>-1.81194867929147</SourceOffsetY>
    <ProjectionOffsetX>1.81607878230797</ProjectionOffsetX>
    <ProjectionOffsetY>-3.70167547875808</ProjectionOffsetY>
    <InPlaneAngle>352.256571533783</InPlaneAngle>
    <OutOfPlaneAngle>6.16452743270646</OutOfPlaneAngle>
    <Matrix>
        -202.928650914342    28.2846172345588   -45.9328548712426    207.003745232722
        -22.8754966450056   -207.056024180522   -26.3784691131834   -552.375657662544
       -0.226852958364683  -0.107383843168593   0.967990932554399   -90.9757636633025
    </Matrix>
  </Projection>
</RTKThreeDCircularGeometry>
