"""Stage 5, policies: latent P control (obs -> action), the CNVAE composite controller, the oracle."""
