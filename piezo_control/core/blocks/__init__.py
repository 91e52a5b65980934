"""Plant blocks, each registered by its ``type`` name in a model file (see piezo_control.core.modelfile).

Signal chain, u [V] -> d [µm], seed 000's stage:

    amplifier (G_VA, Eq. 8) -> pea_dynamics (G_PEA, Eq. 9) -> mpi (Eqs. 3–6) -> creep -> ... -> sensor

Linear blocks (``linear``, and its kinds ``amplifier``, ``pea_dynamics``: any order, num/den or A/B/C/D,
see ``Linear``) may sit anywhere: the Plant discretises every maximal run of consecutive linear blocks
jointly (one ZOH cascade, piezo_control.core.models.linear), driven by the held DAC output for a run at
the start of the chain and by the previous block's sampled output otherwise.  Every other block acts on
sampled signals and has ``step(x) -> y`` at the same sample, a vectorised ``run(xs)`` and ``reset()``;
``step`` also takes arrays of shape (B,) for B scenarios advanced together (shared parameters), and
``batch(rows)`` (a classmethod) gives the path for B rows with per-row parameters
(``piezo_control.core.plant.PlantBatch``; blocks without one fall back to a per-row loop, with a
``BatchFallbackWarning``).

Modules: ``base`` (registry, ``Block``), ``standard`` (the blocks above), ``effects`` (the diagnosis
catalog).
"""
from __future__ import annotations

from piezo_control.core.blocks.base import (BLOCK_TYPES, BatchFallbackWarning, Block, RowLoop, _finite,  # noqa: F401
                                            build_block, register)
from piezo_control.core.blocks.standard import (Amplifier, Creep, CreepBatch, DigitalFilter,  # noqa: F401
                                                FirstOrderBank, Linear, LinearRun, LinearRunBatch, MPIBatch,
                                                MPIHysteresis, PEADynamics, Sensor, SensorBatch)

from piezo_control.core.blocks import effects as _effects  # noqa: E402,F401  (registers the diagnosis catalog: piezo_control/core/blocks/effects.py)
