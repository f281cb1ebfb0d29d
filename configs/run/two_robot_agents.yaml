# The paper's Section VI experiment with one agent per robot, each on its own laptop, over Zenoh.
# Copy this file to both laptops, set the endpoints to the laptops' addresses, then run
#   laptop A: p3dx-hil agent configs/run/two_robot_agents.yaml --robot r0
#   laptop B: p3dx-hil agent configs/run/two_robot_agents.yaml --robot r1
# (needs `pip install 'p3dx-hil[zenoh]'`). With `port: embedded` each agent starts its own emulated
# robot, so the two commands also run side by side on one machine with the endpoints left on 127.0.0.1.
# For real robots, set each robot's port as in two_robot_1m.yaml (this folder).
controller: two_robot_1m        # pretrained actor (see `p3dx-hil train`); its scenario sets the reference
steps: 500                      # ticks to run: 500 at 10 Hz = 50 s, as in the paper's Fig. 3
rate_hz: 10                     # control rate, Hz; 10 matches the robot's 100 ms SIP cycle
look_ahead: 0.3                 # m, the controlled point ahead of the axle centre (l of eq. 22)
dead_time: auto                 # s from a command to the robot acting on it: auto identifies each robot's
                                # online from its SIPs (0-0.5 s); a number fixes it
safety_distance: 0.6            # m between centres (a P3-DX is 0.25 m in radius): a pair that would
                                # come closer than this even if halted now (braking) stops the run
stale_after: 0.5                # s without a good SIP before a robot's link counts as stale (run stops)
cycle: sip                      # when a robot's command is computed: on its own SIP, from its fresh pose
                                # (as ARIA's chained cycle), or `timer`: every robot's at each tick's start
limits:                         # the one clamp every command passes through (0.4 is the ceiling)
  v_max: 0.4                    # m/s
  w_max: 0.4                    # rad/s
filter:                         # odometry Kalman filter: measurement noise and innovation gate
  position_std: 0.01            # m
  heading_std: 0.02             # rad
  velocity_std: 0.02            # m/s
  turn_rate_std: 0.01           # rad/s
  gate: 5.0                     # Mahalanobis distance beyond which a SIP is rejected as a jump
# safety:                       # what a robot's own SIPs may report that stops the run (the defaults)
#   stop_on_stall: true         # a stalled wheel (P3-DX stall bits; MobileSim: hit a wall) stops the run
#   battery_floor: 11.0         # V: a battery below this stops the run (0: never)
#   battery_warn: 11.5          # V: below this the dashboard warns first
#   max_jump: 0.5               # m: odometry moving this much farther in one SIP than the clamp allows
#                               # is a link fault (the run stops), not a pose to restart the filter on
robots:                         # one entry per robot; the first is robot 0 of the formation
  - name: r0                    # unique; names CSV columns and MCAP topics (/r0/pose)
    port: embedded              # an emulated robot the runner starts in-process
    start_pose: [0.0, 0.0, 0.0] # x m, y m, heading rad in the world frame
    offset: [0.0, 0.0]          # where it sits in the formation (delta_i), m
    pinned: true                # b_i = 1: this robot is given the reference trajectory
  - name: r1                    # the follower
    port: embedded              # another emulated robot
    start_pose: [-1.0, -1.5, 0.0] # starts 1 m behind and 1.5 m to the right of r0
    offset: [0.0, -1.0]         # 1 m to the right of the reference: a 1 m separation
    pinned: false               # learns the reference only through r0
emulator:                       # imperfections of embedded robots (ignored for real ones)
  encoder_noise_std: 0.02       # relative std dev per wheel encoder increment (the emulator's default noise)
  slip: 0.0                     # relative std dev per wheel of ground travel against rotation, in [0, 1)
  seed: 1                       # random seed of the noise, for a reproducible run
  response: amrisim             # how the drive answers: amrisim (~0.2 s lag and the ramps of the vendor's simulator)
                                # or ideal (at once, optimistic)
  # dead_time_ms: 100           # override the profile's command dead time, ms in [0, 1000] (lag sweeps)
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>-<robot>/ is created under this folder
  mcap: true                    # also write run.mcap (open it in Foxglove)
agents:                         # one agent per robot; every agent reads this same section
  key_prefix: p3dx/formation1   # Zenoh key of this formation: agents of another formation use another
  peer_timeout: 0.5             # s without a message from another agent before this one stops its robot
  start_timeout: 30.0           # s to wait for every other agent before the run starts
  endpoints:                    # where each robot's agent listens (Zenoh peer mode, no multicast scouting)
    r0: tcp/127.0.0.1:7447      # laptop A's address
    r1: tcp/127.0.0.1:7448      # laptop B's address
