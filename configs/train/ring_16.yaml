# Training of the shipped 16-robot ring actor (controllers/pretrained/ring_16.*): `p3dx-hil train configs/train/ring_16.yaml`
scenario: ring_16               # shape scenario (controllers/scenarios.py, shape_scenario): 16 robots on a ring, 2 m between neighbours,
                                # 4 of 16 pinned (one in four, spread out), range 5 m; starts 1.25 x the shape
                                # reference: paper_sinusoid, q0 = (0.05 t, 20 sin(0.01 t))
seed: 0                         # numpy default_rng seed: same seed + config -> same weights, bit for bit
episodes: 200                   # the recipe's episode budget
steps: 300                      # steps per episode at dt (Z = 300)
dt: 0.1                         # s, the robot's 100 ms SIP cycle
basis: isotropic3               # [|e_q|^2, e_q.e_p, |e_p|^2]; monomial10 = the ten quadratic monomials
weighting: max_degree           # gossip weights: max_degree or metropolis_hastings
initial_weights: [1.5, 1.0, 1.0] # critic and actor start: u = -0.5 e_q - 1.0 e_p (must stabilise the closed loop)
critic_rate: 2.0                # alpha1 of the normalised critic LMS step
actor_rate: 0.5                 # alpha2 of the actor step
actor_pull: 1.0                 # F2 (times I): pull of the actor towards the critic
rate_decay: 0.05                # step scale s_k = 1 / (1 + rate_decay * k), k = episode
excitation_amplitude: 0.05      # m/s^2 per sinusoid of the exploration noise, per axis
excitation_frequencies: [0.3, 0.7, 1.3, 2.9]  # rad/s; phases redrawn every episode
q_weight: 1.0                   # Q = q_weight * I in r_i, the cost the agents learn on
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
