"""cryoplan stage."""
