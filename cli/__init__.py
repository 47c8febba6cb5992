"""Command-line front end of isur: thin commands over the stage libraries."""
