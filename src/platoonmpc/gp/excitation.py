"""Open-loop excitation of a plant over the operating envelope, for GP residual data.

Each episode places the car at a random speed in [v_min, v_max] and drives it for
``episode_s`` seconds with a sequence of random segments (``segment_s`` long). A segment
combines a longitudinal mode — *track* a random target speed with a P-law, or *pulse* a
random constant D in [−1, 1] (full throttle, hard braking) — with a steering mode —
*straight*, *curve* (constant δ), *slalom* (sinusoid) or *steps* (random levels). Steering
amplitudes are a random fraction ``usage ∈ [0, usage_max]`` of the steady-state angle
that reaches the friction-limited lateral acceleration μ g at the current speed,

    δ_lim(v) = (L / v² + K_us) μ g,

with K_us the nominal understeer gradient, so every speed sees gentle to beyond-the-limit
cornering. Commands respect the nominal rate limits (the controller's, so the data match
closed-loop use) and the actuator ranges. An episode ends early if the car leaves the
envelope (v_x < ``v_abort`` or |v_y| > ``slip_abort`` v_x: spinning) and a new one starts,
until ``duration_s`` of data are collected. Each segment also draws a command-rate
limit, a random share of the nominal rate limits: the plant's actuator lags make the
residual depend on the command rate, which z of eq. (4) does not contain, so the data
must span slow (closed-loop-like) and fast (emergency) command changes. Each transition
records the command of the step before (u_prev; zero at an episode's start, where the
plant's actuators are reset to zero) for the ``"lagged"`` regressor.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..vehicle.nominal import NominalModel
from ..vehicle.params import G
from ..vehicle.plant import Plant
from .data import ResidualDataset
from .settings import ExcitationConfig


def collect(make_plant: Callable[[int], Plant], model: NominalModel,
            config: ExcitationConfig = ExcitationConfig(), seed: int = 0,
            metadata: dict | None = None) -> ResidualDataset:
    """Drive plants with random excitation and return the residual dataset.

    Parameters
    ----------
    make_plant : callable
        ``make_plant(episode_seed) -> Plant``; a fresh plant per episode.
    model : NominalModel
        The controller's nominal model; its ``Ts`` is the step of the data [s].
    config : ExcitationConfig
        Envelope and signal settings.
    seed : int
        Seed of everything random (the same seed gives the same dataset).
    metadata : dict, optional
        Extra provenance (e.g. plant parameters) stored with the data.
    """
    rng = np.random.default_rng(seed)
    parts = []
    remaining = int(round(config.duration_s / model.Ts))
    while remaining > 0:
        ep_seed = int(rng.integers(2**31))
        n = min(remaining, int(round(config.episode_s / model.Ts)))
        x, u, up, xn = _episode(make_plant(ep_seed), model, config, n,
                                np.random.default_rng(ep_seed))
        parts.append(ResidualDataset.from_transitions(model, x, u, xn, u_prev=up))
        remaining -= len(x)
    data = ResidualDataset.concat(parts)
    data.metadata = {"nominal": data.metadata["nominal"], "versions": data.metadata["versions"],
                     "source": "excitation", "seed": seed, "episodes": len(parts),
                     "excitation": config.model_dump(), **(metadata or {})}
    return data


def _episode(plant: Plant, model: NominalModel, cfg: ExcitationConfig, n_steps: int,
             rng: np.random.Generator):
    p = model.params
    Ts = model.Ts
    v0 = rng.uniform(cfg.v_min, cfg.v_max)
    plant.reset(np.array([0.0, 0.0, 0.0, v0, 0.0, 0.0]))
    u = np.zeros(2)          # = the plant's actuator state after reset
    xs, us, ups, xns = [], [], [], []
    x = plant.state
    k = 0
    while k < n_steps:
        seg = _Segment(cfg, rng, p)
        dD, dd = seg.rate * p.D_rate_max * Ts, seg.rate * p.delta_rate_max * Ts
        for i in range(max(1, int(round(rng.uniform(*cfg.segment_s) / Ts)))):
            D_cmd, d_cmd = seg.command(i * Ts, x, cfg, p)
            ups.append(u)
            u = np.array([np.clip(D_cmd, u[0] - dD, u[0] + dD),
                          np.clip(d_cmd, u[1] - dd, u[1] + dd)])
            u = np.clip(u, [p.D_min, -p.delta_max], [p.D_max, p.delta_max])
            x_next = plant.step(u, Ts)
            xs.append(x)
            us.append(u)
            xns.append(x_next)
            x = x_next
            k += 1
            if x[3] < cfg.v_abort or abs(x[4]) > cfg.slip_abort * x[3] or k >= n_steps:
                return np.array(xs), np.array(us), np.array(ups), np.array(xns)
    return np.array(xs), np.array(us), np.array(ups), np.array(xns)


class _Segment:
    """One random segment: a longitudinal and a steering mode with their parameters."""

    def __init__(self, cfg: ExcitationConfig, rng: np.random.Generator, p):
        self.pulse = rng.uniform() < cfg.p_pulse
        self.D_level = rng.uniform(-1.0, 1.0)
        self.v_target = rng.uniform(cfg.v_min, cfg.v_max)
        self.D_noise = rng.normal(0.0, 0.05)
        self.steer = rng.choice(["straight", "curve", "slalom", "steps"], p=[0.2, 0.3, 0.3, 0.2])
        self.usage = rng.uniform(0.0, cfg.usage_max)
        self.sign = rng.choice([-1.0, 1.0])
        self.rate = cfg.rate_min ** rng.uniform()        # log-uniform share of the rate limits
        self.freq = rng.uniform(0.05, 0.5)               # Hz
        self.phase = rng.uniform(0, 2 * np.pi)
        self.levels = rng.uniform(-1.0, 1.0, 64)
        self.level_s = rng.uniform(0.3, 1.5)

    def command(self, t: float, x: np.ndarray, cfg: ExcitationConfig, p) -> tuple[float, float]:
        vx = x[3]
        track = cfg.k_speed * (self.v_target - vx) + self.D_noise
        D = self.D_level if self.pulse else track
        if (vx < cfg.v_min and D < 0) or (vx > cfg.v_max and D > 0):
            D = cfg.k_speed * (0.5 * (cfg.v_min + cfg.v_max) - vx)   # back into the envelope
        v = max(vx, cfg.v_min)
        d_lim = (p.wheelbase_m / v**2 + p.understeer_gradient) * cfg.mu * G
        amp = min(self.usage * d_lim, p.delta_max)
        if self.steer == "straight":
            d = 0.02 * amp * np.sin(2 * np.pi * self.freq * t)
        elif self.steer == "curve":
            d = self.sign * amp
        elif self.steer == "slalom":
            d = amp * np.sin(2 * np.pi * self.freq * t + self.phase)
        else:
            d = amp * self.levels[int(t / self.level_s) % len(self.levels)]
        return float(D), float(d)
