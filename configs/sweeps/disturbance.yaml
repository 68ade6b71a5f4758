# lmpc sweep configs/sweeps/disturbance.yaml -o runs/sweep_disturbance
#
# How much of a repeatable disturbance the trial-to-trial learning removes, for the
# parametrized MPC (pmpc) and the LQR baseline: the simulator's disturbance_scale (the
# centre-of-mass offset, fan gain errors and flap biases of configs/circle.yaml, times this
# factor) x three noise seeds x two controllers = 18 runs of three trials each, on a 3 s
# circle. A few minutes on two cores; docs/sweep.md explains every key.
base: ../circle.yaml            # the config every run starts from (relative to this file)
trials: 3                       # trial 1 without learning, then 2 and 3 with it
controllers: [pmpc, lqr]
plant: sim
set:                            # the same for every run
  trajectory: {kind: circle, diameter: 0.2, period: 3.0, direction: ccw, lead_in: 0.5, lead_out: 1.0}
grid:                           # every combination of these values
  simulation.disturbance_scale: [0.5, 1.0, 1.5]
  seed: [0, 1, 2]               # the flights' noise seeds: 1000 seed + trial
