"""Build the simulated stage from the plant node's parameters (model file, seed, temperature)."""
from __future__ import annotations

import copy

from piezo_control.core.modelfile import load_model

from piezo_control.core.plant import Plant


def make_plant(p: dict) -> Plant:
    model = copy.deepcopy(load_model(p["model"]))
    for b in model["blocks"]:
        if b.get("type") == "mpi" and "temperature_c" in p:
            b["temperature_c"] = float(p["temperature_c"])
    seed = None if p.get("seed", -1) < 0 else int(p["seed"])
    return Plant(model, sample_rate_hz=p["sample_rate_hz"], seed=seed)
