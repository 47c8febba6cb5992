"""bioheat stage."""
