# Paper §6.3 "Formation maneuvering": the pentagon of §6.2 with agent 5 as the leader, no
# disturbance, and the centroid driven along a circle by v_d(t) = [sin(0.5 t), cos(0.5 t)].
name: maneuver
dimension: 2
agents:
  - {id: 1, initial: [-0.3639, 0.6361]}
  - {id: 2, initial: [-1.7126, -0.4526]}
  - {id: 3, initial: [0.4919, 0.2706]}
  - {id: 4, initial: [2.0789, -0.0179]}
  - {id: 5, initial: [0.9100, 0.2679]}
radii: {safety: 0.2, sensing: 5.0}
target: {regular_polygon: {circumradius: 1.0}}
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [3, 4], [4, 5]]
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.03, a: 1.0, rc_rule: algorithm}
controller:
  law: ppc
  k: 0.2
  conventional: {k: 0.2}
  robust_conventional: {k: 0.2, epsilon: 0.01, theta: 0.01, w: 1.5}
leader:
  agent: 5
  velocity:                                  # v_d(t) = [sin(0.5 t), cos(0.5 t)]
    - {type: sinusoid, axis: x, wave: sin, amplitude: 1.0, omega: 0.5}
    - {type: sinusoid, axis: y, wave: cos, amplitude: 1.0, omega: 0.5}
simulation: {duration: 20.0, rate_hz: 1000, method: continuous}
