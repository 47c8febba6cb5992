"""sutureplan stage."""
