"""Principal Steering Subspaces: the response probe, steering bases, latent-action envs."""
