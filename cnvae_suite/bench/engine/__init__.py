"""The trial engine: manifests, the trial store, the runner and worker pool, one trial, the method registry."""
