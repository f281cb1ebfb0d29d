# The four robots of the paper's Section V scenario learn the controller on MobileSim/AMRISim (Stage):
#   AMRISim --nomap -r p3dx:r0 -r p3dx:r1 -r p3dx:r2 -r p3dx:r3   # ports 8101-8104
#   p3dx-hil learn configs/learn/four_robot_mobilesim.yaml
# Real time: an episode of 300 ticks is 30 s. The simulator takes one client per robot per run: the session keeps
# the robots connected from episode to episode, an episode's end leaves them standing and SIM_SET_POSE places
# them at the next starts. An episode that ends on the safety distance pauses them (VEL 0, RVEL 0, ENABLE 0) and
# the next one places and enables them again; safety_stops in a row, a stale link, a stall or a signal end the
# session (restart the simulator, then --resume DIR: every capture of the first segment is kept).
controller: four_robot_sim      # the deployed controller's scenario (reference, graph range); its policy is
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
robots:                         # one entry per robot (configs/run/four_robot_sim.yaml's); the first is robot 0
  - name: r0                    # unique; names CSV columns and MCAP topics
    port: socket://127.0.0.1:8101 # the simulator's robot 0 (AMRISim: port 8101 + i)
    simulator: auto             # it says it is one (SYNC2 name, CONFIG serial SIM)
    start_pose: [-3.0, -3.0, 0.785] # nominal start (x m, y m, heading rad): each episode's is drawn around it
    offset: [-1.0, -1.0]        # rear right corner of the 2 m square (delta_i), m
    pinned: true                # b_i = 1: the only robot given the reference trajectory
  - name: r1                    # second robot
    port: socket://127.0.0.1:8102 # the simulator's robot 1 (AMRISim: port 8101 + i)
    simulator: auto             # it says it is one (SYNC2 name, CONFIG serial SIM)
    start_pose: [3.0, -1.0, 0.785] # nominal start
    offset: [1.0, -1.0]         # front right corner
    pinned: false               # learns the reference only through its neighbours
  - name: r2                    # third robot
    port: socket://127.0.0.1:8103 # the simulator's robot 2 (AMRISim: port 8101 + i)
    simulator: auto             # it says it is one (SYNC2 name, CONFIG serial SIM)
    start_pose: [0.0, 0.0, 0.785] # nominal start
    offset: [1.0, 1.0]          # front left corner
    pinned: false               # through its neighbours
  - name: r3                    # fourth robot
    port: socket://127.0.0.1:8104 # the simulator's robot 3 (AMRISim: port 8101 + i)
    simulator: auto             # it says it is one (SYNC2 name, CONFIG serial SIM)
    start_pose: [-1.0, 3.0, 0.785] # nominal start
    offset: [-1.0, 1.0]         # rear left corner
    pinned: false               # through its neighbours
record:                         # each episode's run folder, under the learning folder's episodes/
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>-learn/ unless --out
  mcap: true                    # run.mcap per episode (Foxglove): a simulator's session cannot be run again
  capture: auto                 # raw bytes of every link into <robot>.wire.jsonl (auto: every robot not embedded)
learning:                       # configs/train/four_robot.yaml's keys and values, on the robots
  scenario: four_robot_sim      # the error system the actor is judged on (cost over the centralised LQR)
  seed: 0                       # episode starts, excitation phases: the same seed, the same session
  episodes: 50                  # 25 minutes of real time at most (the embedded config settles after 28)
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
  arena: [-6.0, -6.0, 8.0, 12.0] # x_min, y_min, x_max, y_max (m): leaving it ends the episode; the starts
                                # (-3.5..3.5 m) and the square about q0 in 30 s (to x 2.5, y 6.9 m) with room
  reset: auto                   # the next starts: SIM_SET_POSE; a safety stop pauses the robots, the next episode places them
  safety_stops: 3               # episodes in a row that may end on the safety distance; one is an ordinary outcome
  excitation_schedule:          # explore less as the actor settles (spacing near people), within [floor, 1]
    settle: 0.05                # a mean-actor change of 5 % an episode or more explores in full
    floor: 0.25                 # never below a quarter of excitation_amplitude
  spacing_bound:                # an episode past this separation error ends there (the session goes on)
    error: 0.3                  # m, true where the simulator gives it
    after_step: 250             # from the 25th second: four robots gather from ~6 m apart first
