"""Packaged task files (TOML + .npy), written by `celebi tasks generate`; a package so wheels ship them."""
