# One learner per robot on the 8-robot wedge of configs/learn/wedge_8.yaml: each of eight laptops learns its own
# robot's row of weights and gossips it with the others over Zenoh every tick (the paper's Section IV, issue 30's
# "eight laptops"). As it stands the eight run side by side on this machine, each with its own embedded robot, in
# real time:
#   for i in 0 1 2 3 4 5 6 7; do p3dx-hil learn configs/learn/wedge_8_agents.yaml --robot r$i & done; wait
# On eight laptops: the same file on each, each laptop's address under agents.endpoints; for real robots list them
# under `robots` (as configs/learn/two_robot_mobilesim_agents.yaml) and use `reset: manual`.
# Every learner forms the team's update of every tick from what all eight said of it: all eight hold the same
# weights, bit for bit, after every update (tests/test_eight_agents.py).
controller: wedge_8             # the deployed controller's scenario (reference, graph range); its policy is
                                # not used while learning: the agents' own actors act
steps: 900                      # ticks of a run of the learned actor (`learning.steps` is an episode's)
settle_step: 400                # a run's statistics "after step 400": the robots gather in 20-40 s (an
                                # episode's 300 steps end before it: its summary's "after" is empty)
rate_hz: 10                     # control rate, Hz; 10 matches the robot's 100 ms SIP cycle
look_ahead: 1.0                 # m, the controlled point ahead of the axle centre (l of eq. 22); at 1.0 the
                                # point can move sideways at 0.4 m/s, twice the reference's 0.2 m/s
dead_time: auto                 # s from a command to the robot acting on it: auto identifies each robot's
safety_distance: 0.6            # m between centres: a pair that would come closer than this, even halted
                                # now, stops the episode (the paper's collision)
stale_after: 0.5                # s without a good SIP before a robot's link counts as stale
limits:                         # the one clamp every command passes through, exploring ones too
  v_max: 0.4                    # m/s
  w_max: 0.4                    # rad/s
formation:                      # instead of a robots list: r0..r7, one in four pinned, spread out
  shape: wedge                  # line, column, wedge, ring or grid (configs/run/wedge_8_sim.yaml says which is which)
  robots: 8                     # N in [2, 100]
  spacing: 2.0                  # m between neighbours; nominal starts 1.25 x the shape, drawn around each episode
  range: 5.0                    # m, the communication range (default 2.5 x spacing)
  port: embedded                # emulated robots, started afresh each episode
emulator:                       # the embedded robots' imperfections
  encoder_noise_std: 0.0        # relative std dev per wheel encoder increment (configs/run/four_robot_sim.yaml's)
  seed: 1                       # each episode's emulators are seeded from the learning seed and the episode
  response: amrisim             # ~0.2 s lag and AMRISim's ramps
record:                         # each episode's run folder, under the learning folder's episodes/
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>-learn/ unless --out
  mcap: false                   # no run.mcap per episode (ticks.csv, events.log and summary.json are written)
agents:                         # one learner per robot; every agent reads this same section
  key_prefix: p3dx/learn8       # Zenoh key of this team: another team uses another
  peer_timeout: 0.5             # s without a message from another agent before this one stops its robot
  start_timeout: 60.0           # s to wait for the other agents at each episode's start (eight to boot)
  endpoints:                    # where each robot's agent listens (Zenoh peer mode, no multicast scouting)
    r0: tcp/127.0.0.1:7481      # laptop 0's address
    r1: tcp/127.0.0.1:7482      # laptop 1's address
    r2: tcp/127.0.0.1:7483      # laptop 2's address
    r3: tcp/127.0.0.1:7484      # laptop 3's address
    r4: tcp/127.0.0.1:7485      # laptop 4's address
    r5: tcp/127.0.0.1:7486      # laptop 5's address
    r6: tcp/127.0.0.1:7487      # laptop 6's address
    r7: tcp/127.0.0.1:7488      # laptop 7's address
learning:                       # configs/train/four_robot.yaml's keys and values, on the robots
  scenario: wedge_8             # the error system the actor is judged on: the formation's (may be left out)
  seed: 0                       # episode starts, excitation phases: the same seed, the same session
  episodes: 200                 # the paper's budget; the stop rule ends it sooner (lock-step: 29 episodes)
  stop_tolerance: 0.02          # the recipe's stop: end early once the mean actor's moving average moves
  stop_window: 10               # by < 2 % over this many episodes (0: always all); each costs robot time
  steps: 300                    # ticks per episode (30 s): the recipe's Z
  basis: isotropic3             # [|e_q|^2, e_q.e_p, |e_p|^2]
  weighting: max_degree         # gossip weights
  initial_weights: [1.5, 1.0, 1.0] # the admissible initial policy u = -0.5 e_q - 1.0 e_p
  critic_rate: 2.0              # alpha1
  actor_rate: 0.5               # alpha2
  actor_pull: 1.0               # F2
  rate_decay: 0.05              # s_k = 1 / (1 + rate_decay k)
  excitation_amplitude: 0.05    # m/s^2 per sinusoid and axis, added to every actor's action (inside the clamp)
  excitation_frequencies: [0.3, 0.7, 1.3, 2.9]  # rad/s; phases redrawn every episode
  q_weight: 1.0                 # the cost learned on: the paper's
  r_self: 1.0                   # R_ii
  r_neighbour: 0.3              # R_ij
  benchmark: {q_weight: 1.0, r_self: 1.0, r_neighbour: 0.3}  # the paper's cost, for the ratio to LQR
  start_spread: 0.5             # m, each episode's starts: nominal +/- this per axis
  start_heading: 0.7853981633974483  # rad, and the heading +/- this (pi/4)
  arena: [-7.0, -9.0, 7.0, 13.0] # x_min, y_min, x_max, y_max (m): leaving it ends the episode; it must hold
                                # the starts and the wedge about q0 over an episode (x -4.0..4.3, y -6.7..10.9 m)
  reset: auto                   # the next starts: SIM_SET_POSE (simulators, embedded robots); real robots: manual or drive
