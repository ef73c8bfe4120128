"""Experiment drivers: the shared stages and one module per command (benchmark, evaluate, ablation, stress, scaling, fourdof)."""
