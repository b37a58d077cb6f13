<routes>
    <vType id="car" length="4.4" width="1.8" sigma="0.5"/>
    <!-- the CEI model's vehicle: 4.4 x 1.8 m, 1.5 / 6 m/s^2; speedFactor 1 and maxSpeed = the
         drivers' desired speed (27.8 m/s) so SUMO continues at the same speed after the hand-back -->
    <vType id="cei" length="4.4" width="1.8" accel="1.5" decel="6" speedFactor="1" maxSpeed="27.8" color="255,140,0"/>
    <route id="main" edges="up acc down"/>
    <route id="onramp" edges="ramp acc down"/>
    <flow id="through" type="car" route="main" begin="0" end="60" vehsPerHour="1500" departSpeed="max"/>
    <flow id="ramp" type="car" route="onramp" begin="0" end="60" vehsPerHour="300" departSpeed="max"/>
    <vehicle id="cei.0" type="cei" route="onramp" depart="5" departSpeed="max"/>
    <vehicle id="cei.1" type="cei" route="onramp" depart="20" departSpeed="max"/>
</routes>
