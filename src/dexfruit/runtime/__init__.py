"""The loops that move a robot through `dexfruit.robot`: deploying a policy (and, as #20
lands, teleoperated recording and the policy server). They import robot, policy and data,
never the simulator itself."""
