"""The pure core: NumPy/SciPy only. Nothing under core/ may import rclpy or message types
(tests/test_layout.py checks this).

- formation.py    frameworks, edges, the rigidity matrix and checks, the shape error
- funnel.py       Algorithm 1, rho(t), the bounds, sigma and xi (on arrays, or on floats)
- laws.py         the edge gains (PPC exact and sampled-aware, conventional), the robust law
- controller.py   AgentController (one agent, local frame) and FormationController (stacked)
- disturbance.py  sum-of-sinusoid profiles from plain data, integrated exactly
- scenario.py     YAML -> a validated, frozen Scenario; errors.py: its one-line ScenarioError
- simulate.py     continuous (LSODA) and sampled (ZOH) runs -> Trajectory
- metrics.py      Trajectory -> the summary.json figures
- feasibility.py  sampled-data stability and funnel-width predictions, under delay and loss
- channel.py      the modelled channel delay: seeded per-message delays, latest wins
- rotations.py    the agents' frame rotations and local measurements
- alignment.py    Kabsch: the target shape moved rigidly onto a formation
- reference.py    the teleop reference's slew (acceleration) limit
- generate.py     random scenarios: Henneberg formations, admissible starts, disturbances
- study.py        the Monte Carlo study's draws, one run, the outcome classifier
"""
