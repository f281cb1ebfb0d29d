# Training of the shipped 2-robot actor (controllers/pretrained/two_robot_1m.*): `p3dx-hil train configs/train/two_robot_1m.yaml`
scenario: two_robot_1m          # Section VI experiment: starts (0,0), (-1,-1.5); offsets (0,0), (0,-1); b = (1,0); C_s = 5 m
                                # reference: line_then_circle, OUR CHOICE (0.1 m/s straight for 35 s, then a 1 m circle)
seed: 0                         # numpy default_rng seed: same seed + config -> same weights, bit for bit
episodes: 200                   # the recipe's episode budget
steps: 500                      # steps per episode at dt (the paper's 500 time steps)
dt: 0.1                         # s, the robot's 100 ms SIP cycle
basis: isotropic3               # [|e_q|^2, e_q.e_p, |e_p|^2]; monomial10 = the ten quadratic monomials
weighting: max_degree           # gossip weights: max_degree or metropolis_hastings
initial_weights: [1.5, 1.0, 1.0] # critic and actor start: u = -0.5 e_q - 1.0 e_p (must stabilise the closed loop)
critic_rate: 2.0                # alpha1 of the normalised critic LMS step
actor_rate: 0.5                 # alpha2 of the actor step
actor_pull: 1.0                 # F2 (times I): pull of the actor towards the critic
rate_decay: 0.05                # step scale s_k = 1 / (1 + rate_decay * k), k = episode
excitation_amplitude: 0.1       # m/s^2 per sinusoid, per axis (0.1 not 0.05: cost/LQR 1.035 not 1.039 on 2 robots)
excitation_frequencies: [0.3, 0.7, 1.3, 2.9]  # rad/s; phases redrawn every episode
q_weight: 2.0                   # state weight of the TRAINING cost: 2, not the paper's 1 (see the note below)
r_self: 1.0                     # R_ii
r_neighbour: 0.3                # R_ij
benchmark:                      # the cost every ratio to LQR is measured in: the paper's
  q_weight: 1.0
  r_self: 1.0
  r_neighbour: 0.3
start_spread: 0.5               # m, uniform start jitter per axis around the nominal starts
start_speed: 0.4                # m/s, start speed drawn in [-start_speed, start_speed]
start_heading: 0.7853981633974483  # rad, start heading drawn in [-start_heading, start_heading] (pi/4)
collision_distance: 0.5         # m, an episode ends early if two robots come closer
stop_tolerance: 0.0             # stop once the 10-episode moving average of the mean actor moves by less (0: never)
stop_window: 10                 # episodes in that moving average
# Why q_weight 2 on two robots. Each agent's critic sees only its own local error, so on this asymmetric
# pair (robot 1 pinned, d+b = 2; robot 2 not, d+b = 1) the recipe's fixed point is too soft: trained on the
# paper's cost it learns k_q 0.58, k_p 0.87 against the best shared gain's 0.89, 1.36 (cost/LQR 1.068).
# Doubling the state weight in the cost the agents learn on moves that fixed point to k_q 0.83, k_p 1.15:
# cost/LQR 1.035 in the paper's cost (the benchmark block), and a stiffer slow mode, so the spacing error on
# the circle falls from 2.6 cm to 0.7 cm at a 0.15 m look-ahead. `python benchmarks/bench_training.py` measures both.
