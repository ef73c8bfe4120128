"""Stage 6, bench: methods, manifests, trials, Tables I-III, provenance, media and the pipeline."""
