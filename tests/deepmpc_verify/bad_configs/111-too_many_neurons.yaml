# expect: network.layers: 259 hidden neurons in all exceed 256
# 256 neurons in all is what the proven Lipschitz bound is measured to fit (1-2.5 s; 512 take minutes).
# The paper's wing-rock experiment (Mishra et al., "Deep Model Predictive
# Control", Sec. 4). Values the paper does not give (horizons, Q, R, theta,
# W_bar, buffer, retraining period, noise deviation, run length) are ours:
# see the README, "Choices where the paper is silent".
name: wing rock (paper, Sec. 4)
seed: 0
system:
  dt: 0.05
  states: [roll_angle, roll_rate]
  inputs: [aileron]
  A: [[1, 0.05], [0, 1]]        # linear prior f(x) = A x, g(x) = B
  B: [[0], [0.05]]
constraints:
  x_min: [-pi/6, -pi/3]
  x_max: [pi/6, pi/3]
  u_max: pi/4
uncertainty:
  bound: auto                   # sup |h(x)| over X for the certificate
  model:                        # the true h, seen by the simulator only
    kind: wing_rock_paper
    V0: [0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214]
    amplitude: 4
    switch_period: 50
    noise_bound: 0.1523
    saturation: 0.1523/5
mpc:
  horizon: 20
  Q: [[1, 0], [0, 1]]
  R: [[1]]
  terminal: dare
  governor: {horizon: 80}       # x_N = 0 needs a long horizon: with u' = 0.285
                                # nothing shorter than 55 is feasible
  tightening: rpi
  disturbance_set: matched
adaptive:
  theta: 0.5
  W_bar: [0.25]
network:
  layers: [2, 64, 64, 64, 64, 3]
  activations: [relu, relu, relu, relu, tanh]
  shallow_layers: [2, 3]
  lr: 0.01
  momentum: 0.9
  buffer: {p_max: 100, p0: 50, selection: svd}
  retrain_every: 50
  training_delay: 10
simulation:
  x0: [pi/30, pi/12]
  steps: 400
  controllers: [tube, shallow, deep]
monte_carlo:
  runs: 20
