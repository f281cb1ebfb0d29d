# The paper's Section V scenario (four P3-DX in Player/Stage) on four robots simulated by AMRISim, the
# Stage-based successor of MobileSim, over TCP. The same run as four_robot_sim.yaml (this folder), on the simulator.
# Start it first: `AMRISim --nomap -r p3dx:r0 -r p3dx:r1 -r p3dx:r2 -r p3dx:r3` (ports go by robot
# name in alphabetical order: r0 8101 ... r3 8104; MobileSim: `MobileSim --nomap -r p3dx -r p3dx ...`).
# Each robot is moved to its start_pose with SIM_SET_POSE on connect (the simulator's own placement,
# a column 1 m apart in -y, is overridden) and reports its true pose with every SIP.
# AMRISim accepts ONE client per robot per run: restart it between runs, do not `probe` first.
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
robots:                         # one entry per robot; the first is robot 0 of the formation
  - name: r0                    # unique; names CSV columns and MCAP topics (/r0/pose)
    port: socket://127.0.0.1:8101 # AMRISim's robot r0
    simulator: auto             # auto: a simulator if it says so; true/false force it
    start_pose: [-3.0, -3.0, 0.785] # x m, y m, heading rad in the world frame (the paper: +/-pi/4)
    offset: [-1.0, -1.0]        # rear right corner of the 2 m square (x ahead, y left), m
    pinned: true                # b_i = 1: the only robot given the reference
  - name: r1                    # second robot
    port: socket://127.0.0.1:8102 # AMRISim's robot r1
    simulator: auto             # auto: a simulator if it says so; true/false force it
    start_pose: [3.0, -1.0, 0.785] # x m, y m, heading rad
    offset: [1.0, -1.0]         # front right corner
    pinned: false               # follows through its neighbours
  - name: r2                    # third robot
    port: socket://127.0.0.1:8103 # AMRISim's robot r2
    simulator: auto             # auto: a simulator if it says so; true/false force it
    start_pose: [0.0, 0.0, 0.785] # x m, y m, heading rad
    offset: [1.0, 1.0]          # front left corner
    pinned: false               # follows through its neighbours
  - name: r3                    # fourth robot
    port: socket://127.0.0.1:8104 # AMRISim's robot r3
    simulator: auto             # auto: a simulator if it says so; true/false force it
    start_pose: [-1.0, 3.0, 0.785] # x m, y m, heading rad
    offset: [-1.0, 1.0]         # rear left corner
    pinned: false               # follows through its neighbours
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>/ is created under this folder
  mcap: true                    # also write run.mcap (open it in Foxglove)
  capture: auto                 # raw bytes of every link into <robot>.wire.jsonl; auto: every robot not embedded
