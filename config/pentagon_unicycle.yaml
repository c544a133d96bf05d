# Paper §6.2's pentagon on differential-drive (unicycle) robots: the law moves each robot's
# point xi_i = p_i + d (cos theta_i, sin theta_i), d = 5 % of the mean edge length (0.069 m),
# through the near-identity map (docs/robots.md). The points start at the paper's q(0) and the
# headings are seeded; no wheel limits. Scale 1, 2, 4 gives delta, 2 delta and 4 delta, which
# acts on the bodies' velocity. Sampled at 1 kHz: the ROS system's offline twin.
name: pentagon_unicycle
dimension: 2
agents:
  - {id: 1, initial: [-0.8049, 0.6951]}
  - {id: 2, initial: [-1.3941, -0.1340]}
  - {id: 3, initial: [-0.4940, -0.7153]}
  - {id: 4, initial: [1.5028, 0.1060]}
  - {id: 5, initial: [1.8808, 1.2388]}
radii: {safety: 0.2, sensing: 5.0}
target: {regular_polygon: {circumradius: 1.0}}
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [3, 4], [4, 5]]
robot:
  model: unicycle
  heading_seed: 1                           # each theta_i(0) uniform in [-pi, pi)
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.03, a: 1.0, rc_rule: algorithm}
controller:
  law: ppc
  k: 0.3
  conventional: {k: 0.3}
  robust_conventional: {k: 0.3, epsilon: 0.01, theta: 0.01, w: 1.5}
disturbance:
  scale: 1.0
  components:
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: 0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: -0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 2, axis: y, wave: sin, amplitude: 0.5, omega_pi: 1.0}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: 0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: -0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: y, wave: sin, amplitude: -0.5, omega_pi: 1.0}
simulation: {duration: 20.0, rate_hz: 1000, method: sampled}
