<?xml version="1.0"?>
<!DOCTYPE RTKGEOMETRY>
<RTKThreeDCircularGeometry version="3">
  <Projection>
    <GantryAngle>6.60622645964542</GantryAngle>
    <SourceToIsocenterDistance>241.563916816082</SourceToIsocenterDistance>
    <SourceOffsetX>-0.742552256125672</SourceOffsetX>
    <SourceOffsetY>0.67673546794262</SourceOffsetY>
    <ProjectionOffsetX>1.23263589202588</ProjectionOffsetX>
    <ProjectionOffsetY>-1.50650157503125</ProjectionOffsetY>
    <InPlaneAngle>356.614576225752</InPlaneAngle>
    <OutOfPlaneAngle>3.38438087152496</OutOfPlaneAngle>
    <Matrix>
        0.991225679270794 -0.0589494264301516  -0.118307302723498   -1.23263589202588
       0.0654400728831157   0.996513884962972  0.0517462456324895    1.50650157503125
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>75.419380659372</GantryAngle>
    <SourceToIsocenterDistance>194.07495105218</SourceToIsocenterDistance>
    <SourceOffsetX>-1.20165004337732</SourceOffsetX>
    <SourceOffsetY>2.36217332838694</SourceOffsetY>
    <ProjectionOffsetX>2.1492612409032</ProjectionOffsetX>
    <ProjectionOffsetY>-0.166211366684585</ProjectionOffsetY>
    <InPlaneAngle>9.47902883904034</InPlaneAngle>
    <OutOfPlaneAngle>354.25882540086</OutOfPlaneAngle>
    <Matrix>
        0.232360887490365   0.163860520609806  -0.958727358402885    -2.1492612409032
       -0.136949763963331   0.981398373723848   0.134543651662108   0.166211366684585
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>102.918605450601</GantryAngle>
    <SourceToIsocenterDistance>176.742109892536</SourceToIsocenterDistance>
    <SourceOffsetX>-2.8302490998309</SourceOffsetX>
    <SourceOffsetY>1.25872974706224</SourceOffsetY>
    <ProjectionOffsetX>0.77356110375136</ProjectionOffsetX>
    <ProjectionOffsetY>-4.67871506785721</ProjectionOffsetY>
    <InPlaneAngle>354.037161077273</InPlaneAngle>
    <OutOfPlaneAngle>6.35279714854894</OutOfPlaneAngle>
    <Matrix>
       -0.233560795151532  -0.103245506270148  -0.966845241185581   -0.77356110375136
       0.0840410915315377   0.988482120380409   -0.12585782702096    4.67871506785721
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>194.997696504015</GantryAngle>
    <SourceToIsocenterDistance>244.763782802494</SourceToIsocenterDistance>
    <SourceOffsetX>-2.29376578020225</SourceOffsetX>
    <SourceOffsetY>1.88300595372771</SourceOffsetY>
    <ProjectionOffsetX>-4.83684270501658</ProjectionOffsetX>
    <ProjectionOffsetY>1.50769036635194</ProjectionOffsetY>
    <InPlaneAngle>8.79180673431557</InPlaneAngle>
    <OutOfPlaneAngle>353.671825292932</OutOfPlaneAngle>
    <Matrix>
       -0.950227051878991   0.151913217740426   0.272012727924838    4.83684270501658
        0.175826462810758   0.982228715326814  0.0656643416390847   -1.50769036635194
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>251.007396508281</GantryAngle>
    <SourceToIsocenterDistance>230.724393076374</SourceToIsocenterDistance>
    <SourceOffsetX>-0.604635706120758</SourceOffsetX>
    <SourceOffsetY>2.80940098508425</SourceOffsetY>
    <ProjectionOffsetX>4.89342883959101</ProjectionOffsetX>
    <ProjectionOffsetY>1.33511644190644</ProjectionOffsetY>
    <InPlaneAngle>7.6511662985379</InPlaneAngle>
    <OutOfPlaneAngle>352.302116802523</OutOfPlaneAngle>
    <Matrix>
        -0.30568529413531   0.131941661623591   0.942946392366721   -4.89342883959101
        0.168860197011659   0.982165418728426 -0.0826881135302965   -1.33511644190644
                        0                   0                   0                   1
    </Matrix>
  </Projection>
  <Projection>
    <GantryAngle>345.12773488971</GantryAngle>
    <SourceToIsocenterDistance>202.39078035285</SourceToIsocenterDistance>
    <SourceOffsetX>1.88429899164482</SourceOffsetX>
    <SourceOffsetY>0.713893336549222</SourceOffsetY>
    <ProjectionOffsetX>-3.21343971134697</ProjectionOffsetX>
    <ProjectionOffsetY>-1.63175585365977</ProjectionOffsetY>
    <InPlaneAngle>354.278118247375</InPlaneAngle>
    <OutOfPlaneAngle>4.37185859916645</OutOfPlaneAngle>
    <Matrix>
        0.963635575840201 -0.0994096677251331   0.248040712258901    3.21343971134697
       0.0768919544591595   0.992122376934549  0.0988980107241321    1.63175585365977
                        0                   0                   0                   1
    </Matrix>
  </Projection>
</RTKThreeDCircularGeometry>
