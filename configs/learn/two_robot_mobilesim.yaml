# The robots learn the controller themselves on MobileSim/AMRISim (the Stage simulator the paper learned in):
#   AMRISim --nomap -r p3dx:r0 -r p3dx:r1      # ports 8101 and 8102
#   p3dx-hil learn configs/learn/two_robot_mobilesim.yaml
# Real time: an episode of 300 ticks is 30 s. The simulator takes one client per robot per run, so the
# session keeps both robots connected from episode to episode: an episode's end leaves them standing and
# the next starts are reached by SIM_SET_POSE. An episode that ends on the safety distance pauses the robots
# (VEL 0, RVEL 0, ENABLE 0) and the next places and enables them again; safety_stops in a row, a stale link, a
# stall or a signal end the session (restart the simulator and go on with --resume DIR).
controller: two_robot_1m        # the deployed controller's scenario (reference, graph range); its policy is
                                # not used while learning: the agents' own actors act
steps: 500                      # ticks of a run of the learned actor (`learning.steps` is an episode's)
rate_hz: 10                     # control rate, Hz; 10 matches the robot's 100 ms SIP cycle
look_ahead: 0.3                 # m, the controlled point ahead of the axle centre (l of eq. 22)
dead_time: auto                 # s from a command to the robot acting on it: auto identifies each robot's
safety_distance: 0.6            # m between centres: a pair that would come closer than this, even halted
                                # now, stops the episode (the paper's collision)
stale_after: 0.5                # s without a good SIP before a robot's link counts as stale
limits:                         # the one clamp every command passes through, exploring ones too
  v_max: 0.4                    # m/s
  w_max: 0.4                    # rad/s
robots:                         # one entry per robot; the first is robot 0 of the formation
  - name: r0                    # unique; names CSV columns and MCAP topics
    port: socket://127.0.0.1:8101 # the simulator's first robot
    simulator: auto             # it says it is one (SYNC2 name, CONFIG serial SIM)
    start_pose: [0.0, 0.0, 0.0] # nominal start (x m, y m, heading rad): each episode's is drawn around it
    offset: [0.0, 0.0]          # where it sits in the formation (delta_i), m
    pinned: true                # b_i = 1: this robot is given the reference trajectory
  - name: r1                    # the follower
    port: socket://127.0.0.1:8102 # the simulator's second robot
    simulator: auto             # it says it is one
    start_pose: [-1.0, -1.5, 0.0] # 1 m behind and 1.5 m to the right of r0
    offset: [0.0, -1.0]         # a 1 m separation
    pinned: false               # learns the reference only through r0
record:                         # each episode's run folder, under the learning folder's episodes/
  out_dir: runs                 # runs/<YYYYmmdd-HHMMSS>-learn/ unless --out
  mcap: true                    # run.mcap per episode (Foxglove): a simulator's session cannot be run again
  capture: auto                 # raw bytes of every link into <robot>.wire.jsonl (auto: every robot not embedded)
learning:                       # the training config's keys (`p3dx-hil train`), on the robots
  scenario: two_robot_1m        # the error system the actor is judged on (cost over the centralised LQR)
  seed: 0                       # episode starts, excitation phases: the same seed, the same session
  episodes: 50                  # 25 minutes of real time at most (the embedded config settles after 37)
  stop_tolerance: 0.02          # the recipe's stop: end early once the mean actor's moving average moves
  stop_window: 10               # by < 2 % over this many episodes (0: always all); each costs robot time
  steps: 300                    # ticks per episode (30 s): the formation forms within ~20 s
  basis: isotropic3             # [|e_q|^2, e_q.e_p, |e_p|^2]
  weighting: max_degree         # gossip weights
  initial_weights: [1.5, 1.0, 1.0] # the admissible initial policy u = -0.5 e_q - 1.0 e_p
  critic_rate: 2.0              # alpha1
  actor_rate: 0.5               # alpha2
  actor_pull: 1.0               # F2
  rate_decay: 0.05              # s_k = 1 / (1 + rate_decay k)
  excitation_amplitude: 0.1     # m/s^2 per sinusoid and axis, added to every actor's action (inside the clamp)
  excitation_frequencies: [0.3, 0.7, 1.3, 2.9]  # rad/s; phases redrawn every episode
  q_weight: 2.0                 # the cost learned on, as the shipped 2-robot actor's (configs/train/two_robot_1m.yaml)
  r_self: 1.0                   # R_ii
  r_neighbour: 0.3              # R_ij
  benchmark: {q_weight: 1.0, r_self: 1.0, r_neighbour: 0.3}  # the paper's cost, for the ratio to LQR
  start_spread: 0.5             # m, each episode's starts: nominal +/- this per axis
  start_heading: 0.7853981633974483  # rad, and the heading +/- this (pi/4)
  arena: [-4.0, -5.0, 6.0, 4.0] # x_min, y_min, x_max, y_max (m): leaving it ends the episode
  reset: auto                   # the next starts: SIM_SET_POSE (a simulator); manual: the operator places them; drive
  safety_stops: 3               # episodes in a row that may end on the safety distance; one is an ordinary outcome
  excitation_schedule:          # explore less as the actor settles (spacing near people), within [floor, 1]
    settle: 0.05                # a mean-actor change of 5 % an episode or more explores in full
    floor: 0.25                 # never below a quarter of excitation_amplitude
  spacing_bound:                # an episode past this separation error ends there (the session goes on)
    error: 0.3                  # m, true where the simulator gives it
    after_step: 150             # from the 15th second: the robots gather from their starts first
