"""Identification of the seed-000 plant model from recordings (piezo-identify; no ROS imports).

data.py (loading and checks), segments.py (slow sine / sweep, warm-up), mpi_fit.py (MPI and its direct
inverse), linear_fit.py (second-order blocks from a sweep), pipeline.py (the structures), cli.py,
synth.py (identification data from a simulated stage).  See docs/identification.md.
"""
