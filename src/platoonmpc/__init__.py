"""platoonmpc: distributed, real-time, GP-augmented SQP-MPCC for planar vehicle platooning.

Implements Laganà, Wrona, De Santis, "Real-Time Distributed Model Predictive Control with
Gaussian Process Learning for Planar Vehicle Platooning". Equation numbers in docstrings
refer to that paper.

From Python::

    import platoonmpc
    run = platoonmpc.run("single-braking", gp=True, cars=5)   # a Run
    run.metrics["min_gap_cog_m"]; run.timeseries                # dict; pandas DataFrame
    run.plot(); run.save("runs/braking")
    platoonmpc.load_run("runs/braking")

The names below are importable from here (loaded on first use, so ``import platoonmpc``
stays cheap): the run interface (:mod:`platoonmpc.api`), the controllers and their
configuration, the road, the car and its plants, the scenarios.
"""

__version__ = "0.1.0"

_EXPORTS = {
    # runs (platoonmpc.api)
    "run": "api", "load_run": "api", "Run": "api", "resolve_run": "api",
    # scenarios and the simulator
    "RunConfig": "sim.scenario", "ScenarioConfig": "sim.scenario",
    "SCENARIOS": "names", "simulate": "sim.simulator", "SimResult": "sim.simulator",
    # controllers
    "MpccController": "mpc.controller", "NmpcController": "mpc.nmpc",
    "MpccConfig": "mpc.settings", "default_config": "mpc.settings",
    "Context": "mpc.horizon", "StepResult": "mpc.horizon",
    # road
    "Road": "road.road", "Centerline": "road.centerline", "load_road": "road.files",
    "bundled_roads": "road.files",
    # the car, its model and plants
    "VehicleParams": "vehicle.params", "PAPER_CAR": "vehicle.params",
    "NominalModel": "vehicle.nominal", "Plant": "vehicle.plant",
    "DualTrackPlant": "vehicle.plant", "NominalPlant": "vehicle.plant",
    "PlantParams": "vehicle.plant_params",
    # GP
    "SparseGP": "gp.sparse",
    # process-level scopes (explicit: the library changes no process state by itself)
    "blas_threads": "threads", "graceful_sigint": "interrupt", "Interrupted": "interrupt",
    # errors
    "PlatoonMPCError": "errors", "ConfigError": "errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'platoonmpc' has no attribute {name!r}")
    from importlib import import_module

    value = getattr(import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
