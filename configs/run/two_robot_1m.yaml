# The paper's Section VI experiment on two real Pioneer P3-DX robots, one USB-serial adapter each.
# Before the first run: add yourself to the dialout group (sudo usermod -aG dialout $USER), then log out
# and in again; `p3dx-hil ports` lists the adapters and `p3dx-hil probe /dev/ttyUSB0` checks one robot.
# With two adapters the ttyUSB numbers can swap on re-plug: prefer the stable /dev/serial/by-id/... paths.
# Clear at least 4 m x 4 m of floor; Ctrl-C stops both robots (VEL 0, RVEL 0, motors off, CLOSE).
controller: two_robot_1m        # pretrained actor (see `p3dx-hil train`); its scenario sets the reference
steps: 500                      # ticks to run: 500 at 10 Hz = 50 s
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
  v_max: 0.3                    # m/s; start gently on a real floor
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
    port: /dev/ttyUSB0          # or /dev/serial/by-id/usb-FTDI_..._XXXX-if00-port0 (stable across re-plugs)
    baud: 9600                  # the P3-DX firmware default; one of 9600, 19200, 38400, 57600, 115200, or auto (try each)
    hostbaud: true              # switch to 38400 after connecting, as ARIA does (a 9600 line is 93 % busy with sonar SIPs)
    sonar: false                # the run reads no sonar: off, a SIP is 41 bytes instead of 89
    start_pose: [0.0, 0.0, 0.0] # where you placed it: x m, y m, heading rad in the world frame
    offset: [0.0, 0.0]          # where it sits in the formation (delta_i), m
    pinned: true                # b_i = 1: this robot is given the reference trajectory
  - name: r1                    # the follower
    port: /dev/ttyUSB1          # its own adapter; never the same port as r0
    baud: 9600                  # the P3-DX firmware default
    hostbaud: true              # 38400 for the session; the robot is back at 9600 after it
    sonar: false                # off
    start_pose: [-1.0, -1.5, 0.0] # place it 1 m behind and 1.5 m to the right of r0, facing the same way
    offset: [0.0, -1.0]         # 1 m to the right of the reference: a 1 m separation
    pinned: false               # learns the reference only through r0
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>/ is created under this folder
  mcap: true                    # also write run.mcap (open it in Foxglove)
