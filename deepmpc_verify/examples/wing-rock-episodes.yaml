# The ablation of the paper's central claim (issue 15): do the retrained
# hidden layers help? The wing-rock plant and design of wing-rock.yaml with
# an uncertainty that depends on the state only (no switching in time, small
# noise), so that there is something a function of the state can learn:
# h = 0.2 sin(4 roll_angle) + 0.05 roll_rate, which no constant (the bias
# feature) absorbs. Each run is 5 episodes from the same start: the state
# revisits the region where h varies, while the network, the adaptive
# weights and the buffer carry over (the secondary machine keeps learning
# across episodes). Deep MPC is compared with shallow MPC, with deep MPC
# whose random initial features are frozen (deep_frozen) and with tube MPC;
# the report's "Ablation" section gives the paired differences with their
# confidence intervals, whichever way they go. Nothing here was tuned to
# make deep MPC win.
name: wing rock, state-dependent h, repeated episodes (ablation)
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
  bound: auto                   # proven by interval arithmetic over X
  model:                        # the true h, seen by the simulator only
    kind: expression
    h: ["0.2*sin(4*roll_angle) + 0.05*roll_rate"]
    noise_bound: 0.005
mpc:
  horizon: 20
  Q: [[1, 0], [0, 1]]
  R: [[1]]
  terminal: dare
  governor: {horizon: 80}
  tightening: rpi
  disturbance_set: matched
adaptive:
  theta: 0.5
  W_bar: [0.25]
network:
  layers: [2, 5, 5, 3]
  activations: [relu, relu, tanh]
  shallow_layers: [2, 3]
  lr: 0.01
  momentum: 0.9
  buffer: {p_max: 100, p0: 50, selection: svd}
  retrain_every: 50
  training_delay: 10
simulation:
  x0: [pi/10, pi/12]
  steps: 200
  episodes: 5
  controllers: [tube, shallow, deep, deep_frozen]
monte_carlo:
  runs: 10
