# expect: uncertainty.model.h[0]: 1000000000000 * exp(theta) * omega: the value may exceed 1e+12 in magnitude on X
# h reaches 6.6e12 at a corner of X (issue 12).
# An inverted pendulum with viscous friction (the class of plant the paper
# cites), upright equilibrium at the origin, continuous time discretised by
# forward Euler with dt = 0.05:
#   d theta/dt = omega
#   d omega/dt = (g/l) sin(theta) - b omega + u / (m l^2)  (+ h)
# with g/l = 9.81 1/s^2, b = 0.5 1/s, m l^2 = 1 kg m^2. The unknown matched
# uncertainty h is an unknown load torque, unmodelled Coulomb friction and a
# gravity mismatch.
name: inverted pendulum with friction
seed: 0
system:
  dt: 0.05
  time: continuous
  states: [theta, omega]
  inputs: [torque]
  f: ["omega", "9.81*sin(theta) - 0.5*omega"]
  g: [["0"], ["1"]]
constraints:
  x_min: [-pi/4, -3]
  x_max: [pi/4, 3]
  u_max: 12
uncertainty:
  bound: auto
  model:
    kind: expression
    h: ["1e12*exp(theta)*omega"]
    noise_bound: 0.05
mpc:
  horizon: 20
  Q: [10, 1]
  R: [0.1]
  governor: {horizon: 40}
  tightening: rpi
  disturbance_set: matched
adaptive:
  theta: 0.5
  W_bar: [1.2]
network:
  layers: [2, 5, 5, 3]
  activations: [relu, relu, tanh]
  shallow_layers: [2, 3]
  buffer: {p_max: 100, p0: 50, selection: svd}
  retrain_every: 50
  training_delay: 10
simulation:
  x0: [0.4, 0]
  steps: 400
  controllers: [tube, shallow, deep]
monte_carlo:
  runs: 10
