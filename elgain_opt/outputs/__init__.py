"""Stage 6, outputs: figures and gains files."""
