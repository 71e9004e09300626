# A short campaign for the tests and CI: 8 runs of 5 s, 2 or 3 cars, GP off and on,
# over random loss (independent or in bursts), latency, seeds and mass spread.
name: smoke
description: 8 short lossy-PLF runs (5 s, 2-3 cars), GP off/on
scenario: lossy-plf
changes:
  scenario: {duration_s: 5.0}
grid:
  gp: [false, true]
  cars: [2, 3]
sample:
  n: 2
  seed: 1
  axes:
    seed: {integers: [0, 1000000]}
    loss: {uniform: [0.0, 1.0]}
    burst_s: {choice: [0.0, 0.5]}
    latency_s: {uniform: [0.0, 0.3]}
    mass_spread: {choice: [0.0, 0.2]}
