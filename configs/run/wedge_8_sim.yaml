# Eight embedded robots in a wedge, given by its shape (no robot listed): the formation block lays out the
# robots, their offsets, starts, the pinned robots and the range (controllers/scenarios.py, shape_scenario).
# Reference q0 = (0.05 t, 20 sin(0.01 t)), Section V's; `p3dx-hil run configs/run/wedge_8_sim.yaml --fast`.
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
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>/ is created under this folder
  mcap: false                   # no run.mcap (ticks.csv, events.log and summary.json are written)
