"""The run core: the steppable loop and what it is made of (the team's members, the schedules, the safety
supervisor, the odometry filter and tracker, the tick's snapshot, the listeners, the signals as exceptions).
It imports no composer, no learner and no output: everything that moves robots drives it."""
