"""Packaged default skill configurations (TOML); a package so wheels ship them."""
