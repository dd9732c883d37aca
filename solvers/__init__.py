"""Solvers: batch, fixed-lag and physics (imported as egograph.solvers)."""
