"""Training-side rules: beta schedule and the ELBO loss."""
