"""platoonmpc: distributed, real-time, GP-augmented SQP-MPCC for planar vehicle platooning.

Implements Laganà, Wrona, De Santis, "Real-Time Distributed Model Predictive Control with
Gaussian Process Learning for Planar Vehicle Platooning". Equation numbers in docstrings
refer to that paper.
"""

__version__ = "0.1.0"
