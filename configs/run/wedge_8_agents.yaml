# The 8-robot wedge with one agent per robot, each on its own laptop, over Zenoh (issue 30's "eight laptops").
# Copy this file to every laptop, set the endpoints to the laptops' addresses, then run on laptop i
#   p3dx-hil agent configs/run/wedge_8_agents.yaml --robot ri        # r0 .. r7
# (needs `pip install 'p3dx-hil[zenoh]'`). With `port: embedded` each agent starts its own emulated robot, so the
# eight commands also run side by side on one machine with the endpoints left on 127.0.0.1 (docs/agents.md).
# For real robots, list them under `robots` (as configs/run/two_robot_1m.yaml, each robot's port its laptop's
# adapter) with the offsets, starts and pins `p3dx-hil run configs/run/wedge_8_sim.yaml` records in config.yaml.
controller: wedge_8             # pretrained actor of the wedge_8 scenario (`p3dx-hil train configs/train/wedge_8.yaml`)
steps: 900                      # ticks to run: 900 at 10 Hz = 90 s
settle_step: 400                # summary statistics "after step 400": the robots gather from 1.25 x the wedge
rate_hz: 10                     # control rate, Hz
look_ahead: 1.0                 # m, the controlled point ahead of the axle centre (l of eq. 22), as four_robot_sim's
dead_time: auto                 # s from a command to the robot acting on it: auto identifies each robot's online
safety_distance: 0.6            # m between centres: a pair that would come closer than this even if halted stops the run
stale_after: 0.5                # s without a good SIP before a robot's link counts as stale (run stops)
cycle: sip                      # each robot's command on its own SIP, from its fresh pose
limits:                         # the one clamp every command passes through (0.4 is the ceiling)
  v_max: 0.4                    # m/s
  w_max: 0.4                    # rad/s
formation:                      # instead of a robots list: robots r0..r7, one in four pinned, spread out
  shape: wedge                  # line (abreast, along y), column (along x), wedge (a V opening to -x), ring or grid
  robots: 8                     # N in [2, 100]
  spacing: 2.0                  # m between neighbours (>= safety_distance); the starts are 1.25 x the shape
  range: 5.0                    # m, the communication range (default 2.5 x spacing); must connect the starts
  port: embedded                # emulated robots in-process; socket://127.0.0.1:8101 puts robot i on port 8101 + i
emulator:                       # imperfections of the embedded robots
  encoder_noise_std: 0.0        # relative std dev per wheel encoder increment
  slip: 0.0                     # relative std dev per wheel of ground travel against rotation, in [0, 1)
  seed: 1                       # random seed of the noise, for a reproducible run
  response: amrisim             # ~0.2 s lag and the ramps of the vendor's simulator
record:                         # the run folder
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>-<robot>/ is created under this folder
  mcap: false                   # no run.mcap (ticks.csv, events.log and summary.json are written)
agents:                         # one agent per robot; every agent reads this same section
  key_prefix: p3dx/wedge8       # Zenoh key of this formation: agents of another formation use another
  peer_timeout: 0.5             # s without a message from another agent before this one stops its robot
  start_timeout: 60.0           # s to wait for every other agent before the run starts (8 laptops to boot)
  endpoints:                    # where each robot's agent listens (Zenoh peer mode, no multicast scouting)
    r0: tcp/127.0.0.1:7471      # laptop 0's address
    r1: tcp/127.0.0.1:7472      # laptop 1's address
    r2: tcp/127.0.0.1:7473      # laptop 2's address
    r3: tcp/127.0.0.1:7474      # laptop 3's address
    r4: tcp/127.0.0.1:7475      # laptop 4's address
    r5: tcp/127.0.0.1:7476      # laptop 5's address
    r6: tcp/127.0.0.1:7477      # laptop 6's address
    r7: tcp/127.0.0.1:7478      # laptop 7's address
