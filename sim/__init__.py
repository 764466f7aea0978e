"""rockethil's 6-DOF sounding-rocket flight simulator (the truth everything downstream consumes).

- `sim.config.load_sim_config(raw)` -> `SimConfig` (TOML tables vehicle, motor, aero, environment,
  launch/initial, simulation, fins, recovery),
- `sim.simulation.Simulation(cfg)` (one tick at a time: `.step(fin_cmd_rad=None) -> Truth`) and
  `sim.simulation.simulate(cfg, rate_hz=None) -> Trajectory` (the fast offline path),
- `sim.truth` (the output contract), `sim.io` (CSV writer and summary), `sim.kernel` (the compiled
  physics), `sim.layout` (array layouts), `sim.atmosphere` (US 1976 table), `sim.cli` (`simulate`).

Only the standard library is imported here.
"""
