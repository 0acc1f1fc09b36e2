<?xml version="1.0" encoding="UTF-8"?>
<!-- The MWMR plant FMU (docs/design.md §2 and §3). Value references must match src/model.h. -->
<fmiModelDescription fmiVersion="2.0" modelName="MWMR"
  guid="{6d9157db-4380-4ed7-9d56-179535b5b70a}"
  description="Mecanum-wheeled mobile robot plant: Newton-Euler dynamics with viscous, Coulomb and Stribeck wheel friction and a body-frame velocity disturbance (paper eq. 10, 11, 23-24)"
  author="mwmr contributors" version="0.1.0" license="BSD-3-Clause"
  generationTool="mwmr plant_fmu" variableNamingConvention="structured" numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="MWMR" needsExecutionTool="false" completedIntegratorStepNotNeeded="true"
    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="model.c"/>
      <File name="fmi2_layer.c"/>
    </SourceFiles>
  </ModelExchange>

  <CoSimulation modelIdentifier="MWMR" needsExecutionTool="false" canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="model.c"/>
      <File name="fmi2_layer.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="1"/>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/><DisplayUnit name="deg" factor="57.29577951308232"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg.m2"><BaseUnit kg="1" m="2"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="rad/s2"><BaseUnit rad="1" s="-2"/></Unit>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logEvents" description="instantiation and mode changes"/>
    <Category name="logStatusWarning" description="warnings"/>
    <Category name="logStatusError" description="errors (always logged)"/>
    <Category name="logCalls" description="every FMI function call"/>
    <Category name="logAll" description="all of the above"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.1" tolerance="1e-8"/>

  <ModelVariables>
    <!-- 1 --> <ScalarVariable name="m" valueReference="31" causality="parameter" variability="fixed" initial="exact" description="total mass of the robot (body and wheels)">
      <Real unit="kg" start="20.0"/>
    </ScalarVariable>
    <!-- 2 --> <ScalarVariable name="Jz" valueReference="32" causality="parameter" variability="fixed" initial="exact" description="yaw moment of inertia of the robot about its centre">
      <Real unit="kg.m2" start="1.6"/>
    </ScalarVariable>
    <!-- 3 --> <ScalarVariable name="Jw" valueReference="33" causality="parameter" variability="fixed" initial="exact" description="wheel moment of inertia including reflected motor inertia">
      <Real unit="kg.m2" start="0.005"/>
    </ScalarVariable>
    <!-- 4 --> <ScalarVariable name="D_theta" valueReference="34" causality="parameter" variability="fixed" initial="exact" description="viscous friction coefficient of each wheel (eq. 5, 8)">
      <Real unit="N.m.s/rad" start="0.02"/>
    </ScalarVariable>
    <!-- 5 --> <ScalarVariable name="fc1" valueReference="35" causality="parameter" variability="fixed" initial="exact" description="Coulomb friction torque of wheel 1 (eq. 7, smoothed with tanh)">
      <Real unit="N.m" start="0.1"/>
    </ScalarVariable>
    <!-- 6 --> <ScalarVariable name="fc2" valueReference="36" causality="parameter" variability="fixed" initial="exact" description="Coulomb friction torque of wheel 2 (eq. 7, smoothed with tanh)">
      <Real unit="N.m" start="0.12"/>
    </ScalarVariable>
    <!-- 7 --> <ScalarVariable name="fc3" valueReference="37" causality="parameter" variability="fixed" initial="exact" description="Coulomb friction torque of wheel 3 (eq. 7, smoothed with tanh)">
      <Real unit="N.m" start="0.09"/>
    </ScalarVariable>
    <!-- 8 --> <ScalarVariable name="fc4" valueReference="38" causality="parameter" variability="fixed" initial="exact" description="Coulomb friction torque of wheel 4 (eq. 7, smoothed with tanh)">
      <Real unit="N.m" start="0.11"/>
    </ScalarVariable>
    <!-- 9 --> <ScalarVariable name="fs" valueReference="51" causality="parameter" variability="fixed" initial="exact" description="Stribeck friction: static torque above the Coulomb torque at rest, each wheel (0: no Stribeck effect)">
      <Real unit="N.m" start="0.0"/>
    </ScalarVariable>
    <!-- 10 --> <ScalarVariable name="w_s" valueReference="52" causality="parameter" variability="fixed" initial="exact" description="Stribeck wheel speed: the static excess decays as exp(-(w/w_s)^2)">
      <Real unit="rad/s" start="0.5"/>
    </ScalarVariable>
    <!-- 11 --> <ScalarVariable name="r" valueReference="39" causality="parameter" variability="fixed" initial="exact" description="wheel radius">
      <Real unit="m" start="0.05"/>
    </ScalarVariable>
    <!-- 12 --> <ScalarVariable name="L" valueReference="40" causality="parameter" variability="fixed" initial="exact" description="longitudinal distance from the centre to the wheel axles (eq. 11)">
      <Real unit="m" start="0.35"/>
    </ScalarVariable>
    <!-- 13 --> <ScalarVariable name="l" valueReference="41" causality="parameter" variability="fixed" initial="exact" description="lateral distance from the centre to the wheels (eq. 11)">
      <Real unit="m" start="0.25"/>
    </ScalarVariable>
    <!-- 14 --> <ScalarVariable name="w_eps" valueReference="42" causality="parameter" variability="fixed" initial="exact" description="wheel speed scale of the smooth sign tanh(w/w_eps) in the Coulomb friction">
      <Real unit="rad/s" start="0.01"/>
    </ScalarVariable>
    <!-- 15 --> <ScalarVariable name="h_max" valueReference="43" causality="parameter" variability="fixed" initial="exact" description="upper bound on the integration step inside doStep">
      <Real unit="s" start="0.01"/>
    </ScalarVariable>
    <!-- 16 --> <ScalarVariable name="rel_tol" valueReference="50" causality="parameter" variability="fixed" initial="exact" description="relative tolerance of the step-size control inside doStep (0: fixed-step RK4 with sub-steps of h_max)">
      <Real unit="1" start="1e-11"/>
    </ScalarVariable>
    <!-- 17 --> <ScalarVariable name="x0" valueReference="44" causality="parameter" variability="fixed" initial="exact" description="initial x position">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 18 --> <ScalarVariable name="y0" valueReference="45" causality="parameter" variability="fixed" initial="exact" description="initial y position">
      <Real unit="m" start="0.0"/>
    </ScalarVariable>
    <!-- 19 --> <ScalarVariable name="phi0" valueReference="46" causality="parameter" variability="fixed" initial="exact" description="initial heading">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 20 --> <ScalarVariable name="vx0" valueReference="47" causality="parameter" variability="fixed" initial="exact" description="initial wheel-driven world velocity along x">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 21 --> <ScalarVariable name="vy0" valueReference="48" causality="parameter" variability="fixed" initial="exact" description="initial wheel-driven world velocity along y">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 22 --> <ScalarVariable name="vphi0" valueReference="49" causality="parameter" variability="fixed" initial="exact" description="initial yaw rate">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 23 --> <ScalarVariable name="model_variant" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="0: Newton-Euler dynamics (docs/design.md §2); 1: the paper's eq. (10)">
      <Integer start="0"/>
    </ScalarVariable>
    <!-- 24 --> <ScalarVariable name="tau1" valueReference="24" causality="input" variability="continuous" description="motor torque on wheel 1">
      <Real unit="N.m" start="0.0"/>
    </ScalarVariable>
    <!-- 25 --> <ScalarVariable name="tau2" valueReference="25" causality="input" variability="continuous" description="motor torque on wheel 2">
      <Real unit="N.m" start="0.0"/>
    </ScalarVariable>
    <!-- 26 --> <ScalarVariable name="tau3" valueReference="26" causality="input" variability="continuous" description="motor torque on wheel 3">
      <Real unit="N.m" start="0.0"/>
    </ScalarVariable>
    <!-- 27 --> <ScalarVariable name="tau4" valueReference="27" causality="input" variability="continuous" description="motor torque on wheel 4">
      <Real unit="N.m" start="0.0"/>
    </ScalarVariable>
    <!-- 28 --> <ScalarVariable name="fx" valueReference="28" causality="input" variability="continuous" description="body-frame velocity disturbance along the robot's x axis (eq. 23-24)">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 29 --> <ScalarVariable name="fy" valueReference="29" causality="input" variability="continuous" description="body-frame velocity disturbance along the robot's y axis (eq. 23-24)">
      <Real unit="m/s" start="0.0"/>
    </ScalarVariable>
    <!-- 30 --> <ScalarVariable name="fw" valueReference="30" causality="input" variability="continuous" description="yaw rate disturbance (eq. 23-24)">
      <Real unit="rad/s" start="0.0"/>
    </ScalarVariable>
    <!-- 31 --> <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous" initial="calculated" description="x position in the world frame, including disturbance drift (initial value x0)">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 32 --> <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous" initial="calculated" description="y position in the world frame, including disturbance drift (initial value y0)">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 33 --> <ScalarVariable name="phi" valueReference="2" causality="output" variability="continuous" initial="calculated" description="heading angle, including disturbance drift (initial value phi0)">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 34 --> <ScalarVariable name="vx" valueReference="3" causality="output" variability="continuous" initial="calculated" description="wheel-driven world velocity along x (initial value vx0)">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 35 --> <ScalarVariable name="vy" valueReference="4" causality="output" variability="continuous" initial="calculated" description="wheel-driven world velocity along y (initial value vy0)">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 36 --> <ScalarVariable name="vphi" valueReference="5" causality="output" variability="continuous" initial="calculated" description="wheel-driven yaw rate (initial value vphi0)">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 37 --> <ScalarVariable name="theta1" valueReference="6" causality="output" variability="continuous" initial="exact" description="angle of wheel 1 (encoder)">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 38 --> <ScalarVariable name="theta2" valueReference="7" causality="output" variability="continuous" initial="exact" description="angle of wheel 2 (encoder)">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 39 --> <ScalarVariable name="theta3" valueReference="8" causality="output" variability="continuous" initial="exact" description="angle of wheel 3 (encoder)">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 40 --> <ScalarVariable name="theta4" valueReference="9" causality="output" variability="continuous" initial="exact" description="angle of wheel 4 (encoder)">
      <Real unit="rad" start="0.0"/>
    </ScalarVariable>
    <!-- 41 --> <ScalarVariable name="w1" valueReference="20" causality="output" variability="continuous" initial="calculated" description="speed of wheel 1, w = F(phi) v / r (eq. 11)">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 42 --> <ScalarVariable name="w2" valueReference="21" causality="output" variability="continuous" initial="calculated" description="speed of wheel 2, w = F(phi) v / r (eq. 11)">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 43 --> <ScalarVariable name="w3" valueReference="22" causality="output" variability="continuous" initial="calculated" description="speed of wheel 3, w = F(phi) v / r (eq. 11)">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 44 --> <ScalarVariable name="w4" valueReference="23" causality="output" variability="continuous" initial="calculated" description="speed of wheel 4, w = F(phi) v / r (eq. 11)">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 45 --> <ScalarVariable name="der(x)" valueReference="10" causality="local" variability="continuous" initial="calculated" description="time derivative of x">
      <Real unit="m/s" derivative="31"/>
    </ScalarVariable>
    <!-- 46 --> <ScalarVariable name="der(y)" valueReference="11" causality="local" variability="continuous" initial="calculated" description="time derivative of y">
      <Real unit="m/s" derivative="32"/>
    </ScalarVariable>
    <!-- 47 --> <ScalarVariable name="der(phi)" valueReference="12" causality="local" variability="continuous" initial="calculated" description="time derivative of phi">
      <Real unit="rad/s" derivative="33"/>
    </ScalarVariable>
    <!-- 48 --> <ScalarVariable name="der(vx)" valueReference="13" causality="local" variability="continuous" initial="calculated" description="time derivative of vx">
      <Real unit="m/s2" derivative="34"/>
    </ScalarVariable>
    <!-- 49 --> <ScalarVariable name="der(vy)" valueReference="14" causality="local" variability="continuous" initial="calculated" description="time derivative of vy">
      <Real unit="m/s2" derivative="35"/>
    </ScalarVariable>
    <!-- 50 --> <ScalarVariable name="der(vphi)" valueReference="15" causality="local" variability="continuous" initial="calculated" description="time derivative of vphi">
      <Real unit="rad/s2" derivative="36"/>
    </ScalarVariable>
    <!-- 51 --> <ScalarVariable name="der(theta1)" valueReference="16" causality="local" variability="continuous" initial="calculated" description="time derivative of theta1">
      <Real unit="rad/s" derivative="37"/>
    </ScalarVariable>
    <!-- 52 --> <ScalarVariable name="der(theta2)" valueReference="17" causality="local" variability="continuous" initial="calculated" description="time derivative of theta2">
      <Real unit="rad/s" derivative="38"/>
    </ScalarVariable>
    <!-- 53 --> <ScalarVariable name="der(theta3)" valueReference="18" causality="local" variability="continuous" initial="calculated" description="time derivative of theta3">
      <Real unit="rad/s" derivative="39"/>
    </ScalarVariable>
    <!-- 54 --> <ScalarVariable name="der(theta4)" valueReference="19" causality="local" variability="continuous" initial="calculated" description="time derivative of theta4">
      <Real unit="rad/s" derivative="40"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="31" dependencies="31"/>
      <Unknown index="32" dependencies="32"/>
      <Unknown index="33" dependencies="33"/>
      <Unknown index="34" dependencies="34"/>
      <Unknown index="35" dependencies="35"/>
      <Unknown index="36" dependencies="36"/>
      <Unknown index="37" dependencies="37"/>
      <Unknown index="38" dependencies="38"/>
      <Unknown index="39" dependencies="39"/>
      <Unknown index="40" dependencies="40"/>
      <Unknown index="41" dependencies="33 34 35 36"/>
      <Unknown index="42" dependencies="33 34 35 36"/>
      <Unknown index="43" dependencies="33 34 35 36"/>
      <Unknown index="44" dependencies="33 34 35 36"/>
    </Outputs>
    <Derivatives>
      <Unknown index="45" dependencies="28 29 33 34"/>
      <Unknown index="46" dependencies="28 29 33 35"/>
      <Unknown index="47" dependencies="30 36"/>
      <Unknown index="48" dependencies="24 25 26 27 33 34 35 36"/>
      <Unknown index="49" dependencies="24 25 26 27 33 34 35 36"/>
      <Unknown index="50" dependencies="24 25 26 27 33 34 35 36"/>
      <Unknown index="51" dependencies="33 34 35 36"/>
      <Unknown index="52" dependencies="33 34 35 36"/>
      <Unknown index="53" dependencies="33 34 35 36"/>
      <Unknown index="54" dependencies="33 34 35 36"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="31" dependencies="17"/>
      <Unknown index="32" dependencies="18"/>
      <Unknown index="33" dependencies="19"/>
      <Unknown index="34" dependencies="20"/>
      <Unknown index="35" dependencies="21"/>
      <Unknown index="36" dependencies="22"/>
      <Unknown index="41" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="42" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="43" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="44" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="45" dependencies="19 20 28 29"/>
      <Unknown index="46" dependencies="19 21 28 29"/>
      <Unknown index="47" dependencies="22 30"/>
      <Unknown index="48" dependencies="1 3 4 5 6 7 8 9 10 11 12 13 14 19 20 21 22 23 24 25 26 27"/>
      <Unknown index="49" dependencies="1 3 4 5 6 7 8 9 10 11 12 13 14 19 20 21 22 23 24 25 26 27"/>
      <Unknown index="50" dependencies="2 3 4 5 6 7 8 9 10 11 12 13 14 19 20 21 22 24 25 26 27"/>
      <Unknown index="51" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="52" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="53" dependencies="11 12 13 19 20 21 22"/>
      <Unknown index="54" dependencies="11 12 13 19 20 21 22"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
