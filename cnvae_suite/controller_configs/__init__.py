"""Controller configs (robosuite-style JSON) shipped as package data: cnvae_suite.controller_configs."""
