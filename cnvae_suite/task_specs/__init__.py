"""Task-variant specs (object sets) shipped as package data: cnvae_suite.task_specs."""
