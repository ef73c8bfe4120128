"""cnvae-suite."""
