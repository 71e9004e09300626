# The reliability campaign (issue 13): 1040 runs of a 25 s lossy-PLF braking manoeuvre
# (the leader brakes from 22 to 10 m/s at 4 m/s^2 at t = 8 s, then speeds up to 18 m/s
# from t = 16 s), 3-5 cars with +-20 % mass and +-15 % tyre stiffness spread, GP off and
# on, over V2V loss 0-100 % (independent or in bursts of 0.2-2 s), latency 0-0.5 s, a
# full V2V outage from 6 s or 12 s on (or none) and radar noise 0-5x the default.
name: reliability
description: 1040 lossy-PLF braking runs over loss, bursts, latency, outages, radar noise, mass spread, GP off/on
scenario: lossy-plf
changes:
  scenario:
    duration_s: 25.0
    speed: {v0: 22.0, v1: 22.0,
            steps: [{t_s: 8.0, v: 10.0, accel: 4.0}, {t_s: 16.0, v: 18.0, accel: 2.0}]}
grid:
  gp: [false, true]
  mass_spread: [0.2]
  tyre_spread: [0.15]
sample:
  n: 520
  seed: 2026
  axes:
    seed: {integers: [0, 2147483647]}
    cars: {choice: [3, 4, 5]}
    loss: {uniform: [0.0, 1.0]}
    burst_s: {choice: [0.0, 0.2, 0.5, 1.0, 2.0]}
    latency_s: {uniform: [0.0, 0.5]}
    outage_start_s: {choice: [null, 6.0, 12.0]}
    radar_noise: {uniform: [0.0, 5.0]}
