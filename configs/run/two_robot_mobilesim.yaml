# The paper's Section VI experiment on two robots simulated by MobileSim (or AMRISim) over TCP.
# Start the simulator first with two P3-DX robots, e.g. `AMRISim --nomap -r p3dx:r0 -r p3dx:r1`; the
# first robot (by name, alphabetically) listens on TCP port 8101, the second on 8102.
# The simulator puts its robots where it likes (--nomap: robot k at (0, -k m)); the runner moves each
# to its start_pose below with SIM_SET_POSE on connect, so the simulator's world is the run's, and asks
# for the true pose with every SIP (ticks.csv r0.true_x..., summary.json true_separation_error).
# AMRISim accepts ONE client per robot per run: do not `probe` before `run`, restart it between runs.
controller: two_robot_1m        # pretrained actor (see `p3dx-hil train`); its scenario sets the reference
steps: 500                      # ticks to run: 500 at 10 Hz = 50 s
rate_hz: 10                     # control rate, Hz; 10 matches the simulated 100 ms SIP cycle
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
# safety:                       # what a robot's own SIPs may report that stops the run (the defaults)
#   stop_on_stall: true         # a stalled wheel (P3-DX stall bits; MobileSim: hit a wall) stops the run
#   battery_floor: 11.0         # V: a battery below this stops the run (0: never)
#   battery_warn: 11.5          # V: below this the dashboard warns first
#   max_jump: 0.5               # m: odometry moving this much farther in one SIP than the clamp allows
#                               # is a link fault (the run stops), not a pose to restart the filter on
robots:                         # one entry per robot; the first is robot 0 of the formation
  - name: r0                    # unique; names CSV columns and MCAP topics (/r0/pose)
    port: socket://127.0.0.1:8101 # MobileSim's first robot
    start_pose: [0.0, 0.0, 0.0] # x m, y m, heading rad in the world frame
    offset: [0.0, 0.0]          # where it sits in the formation (delta_i), m
    pinned: true                # b_i = 1: this robot is given the reference trajectory
    simulator: auto             # auto: a simulator if it says so (MobileSim/AMRISim, serial SIM); true/false force it
  - name: r1                    # the follower
    port: socket://127.0.0.1:8102 # MobileSim's second robot
    start_pose: [-1.0, -1.5, 0.0] # 1 m behind and 1.5 m to the right of r0
    offset: [0.0, -1.0]         # 1 m to the right of the reference: a 1 m separation
    pinned: false               # learns the reference only through r0
    simulator: auto             # placed at start_pose in the simulator on connect
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>/ is created under this folder
  mcap: true                    # also write run.mcap (open it in Foxglove)
  capture: auto                 # raw bytes of every link into <robot>.wire.jsonl; auto: every robot not embedded
