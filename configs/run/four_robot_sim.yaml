# The paper's Section V scenario: four robots in a square formation on embedded emulated robots.
# Reference q0 = (0.05 t, 20 sin(0.01 t)) from the controller's scenario; only r0 is given it.
controller: four_robot_sim      # pretrained actor for the 4-robot scenario (see `p3dx-hil train`)
steps: 900                      # ticks to run: 900 at 10 Hz = 90 s, long enough to see the formation hold
settle_step: 400                # summary statistics "after step 400": the robots start up to 6 m apart and
                                # gather in 20-40 s (the training episode is 300 steps)
rate_hz: 10                     # control rate, Hz
look_ahead: 1.0                 # m, the controlled point ahead of the axle centre (l of eq. 22). The point
                                # moves sideways at most l * w_max: at 0.3 that is 0.12 m/s against the
                                # reference's 0.2 m/s, and the team weaves in a limit cycle (+/-50 deg,
                                # 8 cm RMS spacing error); at 1.0 it has 0.4 m/s and the formation settles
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
    port: embedded              # an emulated robot the runner starts in-process
    start_pose: [-3.0, -3.0, 0.785] # x m, y m, heading rad in the world frame (the paper: +/-pi/4)
    offset: [-1.0, -1.0]        # rear right corner of the 2 m square (x ahead, y left), m
    pinned: true                # b_i = 1: the only robot given the reference
  - name: r1                    # second robot
    port: embedded              # emulated
    start_pose: [3.0, -1.0, 0.785] # x m, y m, heading rad
    offset: [1.0, -1.0]         # front right corner
    pinned: false               # follows through its neighbours
  - name: r2                    # third robot
    port: embedded              # emulated
    start_pose: [0.0, 0.0, 0.785] # x m, y m, heading rad
    offset: [1.0, 1.0]          # front left corner
    pinned: false               # follows through its neighbours
  - name: r3                    # fourth robot
    port: embedded              # emulated
    start_pose: [-1.0, 3.0, 0.785] # x m, y m, heading rad
    offset: [-1.0, 1.0]         # rear left corner
    pinned: false               # follows through its neighbours
emulator:                       # imperfections of the embedded robots
  encoder_noise_std: 0.0        # relative std dev per wheel encoder increment
  slip: 0.0                     # relative std dev per wheel of ground travel against rotation, in [0, 1)
  seed: 1                       # random seed of the noise, for a reproducible run
  response: amrisim             # how the drive answers: amrisim (~0.2 s lag and the ramps of the vendor's simulator)
                                # or ideal (at once, optimistic)
  # dead_time_ms: 100           # override the profile's command dead time, ms in [0, 1000] (lag sweeps)
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>/ is created under this folder
  mcap: true                    # also write run.mcap (open it in Foxglove)
